"""Stateless collocation sampling with a time curriculum driven by the global step.

Every batch is a pure function of ``(seed, rank, step)``: nothing is stored between calls, so a run
resumed from a checkpoint draws exactly the points an uninterrupted run would, and each DDP rank
draws its own points. States are uniform over the domain box; time-to-go ``tau`` is uniform on
``[0, tau_max(step)]`` where the curriculum grows ``tau_max`` linearly from 0 to the horizon over
``curriculum_steps`` steps after an optional pretraining phase (``pretrain_steps``, all ``tau = 0``,
for fitting the terminal condition when it is not imposed exactly). A fraction
``terminal_fraction`` of every batch sits at ``tau = 0``.

Two optional importance-sampling shares (both keep the batch a pure function of ``(seed, rank, step)``
and, for the band, of the network's current parameters, which a checkpoint restores):

* ``focus_fraction`` of the batch is drawn uniformly from a sub-box ``[focus_lo, focus_hi]`` of the
  domain (where the value matters most, e.g. away from an R-CLVF's divergence);
* ``band_fraction`` of the batch is chosen near the level set ``V = band_level``: the sampler draws
  ``band_pool`` times as many uniform candidates (:meth:`CollocationSampler.band_candidates`) and
  :func:`select_band` keeps those with the smallest ``|V - band_level|`` under the current network.
  With ``band_tau="leading"`` the candidates' ``tau`` lies in the leading slab
  ``[tau_max - band_tau_width T, tau_max]`` of the curriculum instead of in ``[0, tau_max]``.

The curriculum (``curriculum="linear"``, default) grows ``tau_max`` with the step alone. With
``curriculum="residual"`` it is paced by the network: :meth:`CollocationSampler.pace_probe` draws
``pace_points`` states in each of ``pace_levels`` slabs of ``[0, T]`` (the same on every rank), and
:meth:`CollocationSampler.paced_tau_max` sets ``tau_max`` to the top of the first slab whose RMS
residual exceeds ``pace_tolerance`` (all of ``[0, T]`` when none does), never below the linear
schedule, which stays the deadline. Both keep every batch a function of the step key and the network.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from neural_ras.validation import is_number


def curriculum_share(step: int, pretrain_steps: int, curriculum_steps: int) -> float:
    """The share of the horizon the linear curriculum samples at ``step``: 0 while pretraining, then growing
    to 1 over ``curriculum_steps`` steps (1 at once for 0)."""
    if step < pretrain_steps:
        return 0.0
    if curriculum_steps == 0:
        return 1.0
    return min(1.0, (step - pretrain_steps + 1) / curriculum_steps)


@dataclass(frozen=True)
class CollocationSampler:
    """Uniform samples of ``(x, tau)``.

    Attributes:
        lo, hi: the state domain, ``n`` entries.
        horizon: ``T > 0``, the largest time-to-go.
        batch_size: points per step and rank (``>= 1``).
        curriculum_steps: steps over which ``tau_max`` grows to ``T`` (0: full horizon at once).
        pretrain_steps: leading steps with every ``tau = 0``.
        terminal_fraction: share of each batch at ``tau = 0``, in ``[0, 1)``.
        seed: base seed.
        focus_lo, focus_hi: a sub-box of the domain (both or neither), ``n`` entries.
        focus_fraction: share of each batch drawn uniformly from the focus box, in ``[0, 1)``.
        band_fraction: share of each batch chosen near ``V = band_level``, in ``[0, 1)``; with
            ``focus_fraction`` it must leave at least one uniform point.
        band_pool: candidates per band point (``>= 1``; 1 means no selection, just uniform points).
        band_level: the level the band share concentrates on (0 for reach/avoid zero level sets).
        band_tau: ``uniform`` (band candidates' ``tau`` in ``[0, tau_max]``) or ``leading`` (in the slab
            ``[tau_max - band_tau_width T, tau_max]``).
        band_tau_width: the leading slab's width as a fraction of ``T``, in ``(0, 1]``.
        curriculum: ``linear`` (``tau_max`` from the step) or ``residual`` (paced by the residual,
            the linear schedule as its floor).
        pace_levels, pace_points: slabs of ``[0, T]`` and probe states per slab for ``residual``.
        pace_tolerance: RMS residual (value units per unit time) a slab must not exceed to count as learnt.
    """

    lo: Sequence[float]
    hi: Sequence[float]
    horizon: float
    batch_size: int
    curriculum_steps: int = 0
    pretrain_steps: int = 0
    terminal_fraction: float = 0.0
    seed: int = 0
    focus_lo: Sequence[float] | None = None
    focus_hi: Sequence[float] | None = None
    focus_fraction: float = 0.0
    band_fraction: float = 0.0
    band_pool: int = 4
    band_level: float = 0.0
    band_tau: str = "uniform"
    band_tau_width: float = 0.1
    curriculum: str = "linear"
    pace_levels: int = 8
    pace_points: int = 64
    pace_tolerance: float = 0.05

    def __post_init__(self) -> None:
        object.__setattr__(self, "lo", tuple(float(v) for v in self.lo))
        object.__setattr__(self, "hi", tuple(float(v) for v in self.hi))
        if len(self.lo) != len(self.hi) or any(not a < b for a, b in zip(self.lo, self.hi)):
            raise ValueError(f"sampler domain needs lo < hi of equal length, got {list(self.lo)}, {list(self.hi)}")
        if not self.horizon > 0:
            raise ValueError(f"sampler horizon must be > 0, got {self.horizon}")
        if self.batch_size < 1:
            raise ValueError(f"sampler batch_size must be >= 1, got {self.batch_size}")
        if self.curriculum_steps < 0 or self.pretrain_steps < 0:
            raise ValueError(
                f"curriculum_steps and pretrain_steps must be >= 0, got {self.curriculum_steps}, {self.pretrain_steps}"
            )
        if not 0.0 <= self.terminal_fraction < 1.0:
            raise ValueError(f"terminal_fraction must be in [0, 1), got {self.terminal_fraction}")
        self._check_focus()
        if not 0.0 <= self.band_fraction < 1.0:
            raise ValueError(f"band_fraction must be in [0, 1), got {self.band_fraction}")
        if not is_number(self.band_level) or not math.isfinite(self.band_level):
            raise ValueError(f"band_level must be a finite number (or 'auto' in the training config), got "
                             f"{self.band_level!r}")
        if not isinstance(self.band_pool, int) or isinstance(self.band_pool, bool) or self.band_pool < 1:
            raise ValueError(f"band_pool must be an integer >= 1, got {self.band_pool!r}")
        self._check_time_options()
        if self.focus_count + self.band_count >= self.batch_size:
            raise ValueError(
                f"focus_fraction {self.focus_fraction} + band_fraction {self.band_fraction} leave no uniform point "
                f"in a batch of {self.batch_size}"
            )

    def _check_time_options(self) -> None:
        if self.band_tau not in ("uniform", "leading"):
            raise ValueError(f"band_tau must be 'uniform' or 'leading', got {self.band_tau!r}")
        if not 0.0 < self.band_tau_width <= 1.0:
            raise ValueError(f"band_tau_width must be in (0, 1], got {self.band_tau_width}")
        if self.curriculum not in ("linear", "residual"):
            raise ValueError(f"curriculum must be 'linear' or 'residual', got {self.curriculum!r}")
        for name in ("pace_levels", "pace_points"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
        if not self.pace_tolerance > 0:
            raise ValueError(f"pace_tolerance must be > 0, got {self.pace_tolerance}")

    def _check_focus(self) -> None:
        if (self.focus_lo is None) != (self.focus_hi is None):
            raise ValueError("sampler focus needs both focus_lo and focus_hi (or neither)")
        if self.focus_lo is None:
            if self.focus_fraction != 0.0:
                raise ValueError(f"focus_fraction {self.focus_fraction} needs a focus box (focus_lo, focus_hi)")
            return
        object.__setattr__(self, "focus_lo", tuple(float(v) for v in self.focus_lo))
        object.__setattr__(self, "focus_hi", tuple(float(v) for v in self.focus_hi))
        box = list(zip(self.focus_lo, self.focus_hi))
        if len(box) != len(self.lo) or any(not (lo <= a < b <= hi) for (a, b), lo, hi in zip(box, self.lo, self.hi)):
            raise ValueError(
                f"focus box lo {list(self.focus_lo)}, hi {list(self.focus_hi)} must be a non-empty sub-box of the "
                f"domain lo {list(self.lo)}, hi {list(self.hi)}"
            )
        if not 0.0 <= self.focus_fraction < 1.0:
            raise ValueError(f"focus_fraction must be in [0, 1), got {self.focus_fraction}")

    @property
    def focus_count(self) -> int:
        """Points per batch drawn from the focus box."""
        return int(self.focus_fraction * self.batch_size)

    @property
    def band_count(self) -> int:
        """Points per batch chosen near ``V = band_level`` (the rest of :meth:`sample`'s batch)."""
        return int(self.band_fraction * self.batch_size)

    def pretraining(self, step: int) -> bool:
        """Whether ``step`` belongs to the terminal-condition pretraining phase."""
        return step < self.pretrain_steps

    def tau_max(self, step: int) -> float:
        """Largest time-to-go sampled at ``step``."""
        return self.horizon * curriculum_share(step, self.pretrain_steps, self.curriculum_steps)

    def generator(self, step: int, rank: int = 0, stream: int = 0) -> torch.Generator:
        """The CPU generator of ``(seed, rank, step)`` (independent streams for every triple; ``stream`` 1
        is the band candidates')."""
        key = [int(self.seed), int(rank), int(step)] + ([int(stream)] if stream else [])
        state = np.random.SeedSequence(key).generate_state(2, dtype=np.uint32)
        return torch.Generator().manual_seed(int(state[0]) << 32 | int(state[1]))

    def _uniform(self, gen: torch.Generator, count: int, lo: Sequence[float], hi: Sequence[float]) -> Tensor:
        lo_t = torch.tensor(lo, dtype=torch.float64)
        hi_t = torch.tensor(hi, dtype=torch.float64)
        return lo_t + (hi_t - lo_t) * torch.rand(count, len(lo), generator=gen, dtype=torch.float64)

    def paced_tau_max(self, step: int, slab_rms: Tensor) -> float:
        """``tau_max`` of the residual-paced curriculum from the RMS residual ``(pace_levels,)`` of each slab of
        :meth:`pace_probe`: the top of the first slab above ``pace_tolerance``, at least :meth:`tau_max`."""
        if self.pretraining(step):
            return 0.0
        failing = (slab_rms > self.pace_tolerance).nonzero()
        learnt = int(failing[0]) if failing.numel() else self.pace_levels
        return max(self.horizon * min(learnt + 1, self.pace_levels) / self.pace_levels, self.tau_max(step))

    def states(
        self,
        step: int,
        rank: int,
        count: int,
        device: torch.device | str | None = None,
        dtype: torch.dtype = torch.float32,
    ) -> Tensor:
        """``count`` uniform states ``(count, n)`` of the domain for ``step`` on ``rank`` (their own stream;
        the starts of supervision rollouts)."""
        states = self._uniform(self.generator(step, rank, stream=3), count, self.lo, self.hi)
        return states.to(device=device, dtype=dtype)

    def pace_probe(
        self, step: int, device: torch.device | str | None = None, dtype: torch.dtype = torch.float32
    ) -> tuple[Tensor, Tensor]:
        """``pace_levels * pace_points`` probe points ``(states, tau)``, slab by slab: slab ``j`` has ``tau``
        uniform in ``[j T / L, (j + 1) T / L]``. Their own stream, the same on every rank."""
        gen = self.generator(step, 0, stream=2)
        count = self.pace_levels * self.pace_points
        states = self._uniform(gen, count, self.lo, self.hi)
        slab = torch.arange(self.pace_levels, dtype=torch.float64).repeat_interleave(self.pace_points)
        tau = (slab + torch.rand(count, generator=gen, dtype=torch.float64)) * (self.horizon / self.pace_levels)
        return states.to(device=device, dtype=dtype), tau.to(device=device, dtype=dtype)

    def _domain_points(
        self, gen: torch.Generator, count: int, tau_max: float, tau_min: float = 0.0
    ) -> tuple[Tensor, Tensor]:
        """``count`` uniform states of the domain and their ``tau`` in ``[tau_min, tau_max]`` (float64)."""
        states = self._uniform(gen, count, self.lo, self.hi)
        return states, tau_min + (tau_max - tau_min) * torch.rand(count, generator=gen, dtype=torch.float64)

    def sample(
        self,
        step: int,
        rank: int = 0,
        device: torch.device | str | None = None,
        dtype: torch.dtype = torch.float32,
        tau_max: float | None = None,
    ) -> tuple[Tensor, Tensor]:
        """``(states (B, n), tau (B,))`` for ``step`` on ``rank``, ``B = batch_size - band_count`` (the band
        share comes from :meth:`band_candidates`). The first ``terminal_fraction`` share of the batch has
        ``tau = 0``; the last ``focus_count`` states lie in the focus box. ``tau_max``: the curriculum's
        (default :meth:`tau_max` of the step; :meth:`paced_tau_max` for the residual-paced one)."""
        gen = self.generator(step, rank)
        count = self.batch_size - self.band_count
        states, tau = self._domain_points(gen, count, self.tau_max(step) if tau_max is None else tau_max)
        tau[: int(self.terminal_fraction * self.batch_size)] = 0.0
        if self.focus_count:
            states[count - self.focus_count :] = self._uniform(gen, self.focus_count, self.focus_lo, self.focus_hi)
        return states.to(device=device, dtype=dtype), tau.to(device=device, dtype=dtype)

    def band_candidates(
        self,
        step: int,
        rank: int = 0,
        device: torch.device | str | None = None,
        dtype: torch.dtype = torch.float32,
        tau_max: float | None = None,
    ) -> tuple[Tensor, Tensor]:
        """``band_pool * band_count`` uniform candidates ``(states, tau)`` for the band share of ``step``
        (their own stream, so the uniform batch does not depend on the band settings); ``tau`` in
        ``[0, tau_max]``, or in the leading slab for ``band_tau="leading"``."""
        top = self.tau_max(step) if tau_max is None else tau_max
        bottom = max(0.0, top - self.band_tau_width * self.horizon) if self.band_tau == "leading" else 0.0
        gen = self.generator(step, rank, stream=1)
        states, tau = self._domain_points(gen, self.band_pool * self.band_count, top, bottom)
        return states.to(device=device, dtype=dtype), tau.to(device=device, dtype=dtype)


def select_band(values: Tensor, level: float, count: int) -> Tensor:
    """Indices ``(count,)`` of the ``count`` entries of ``values (N,)`` closest to ``level``, in index order
    (ties broken by index, so the choice is deterministic)."""
    if not 0 <= count <= values.shape[0]:
        raise ValueError(f"cannot select {count} of {values.shape[0]} candidates")
    order = torch.sort((values - level).abs(), stable=True).indices[:count]
    return torch.sort(order).values
