"""Stateless collocation sampling with a time curriculum driven by the global step.

Every batch is a pure function of ``(seed, rank, step)``: nothing is stored between calls, so a run
resumed from a checkpoint draws exactly the points an uninterrupted run would, and each DDP rank
draws its own points. States are uniform over the domain box; time-to-go ``tau`` is uniform on
``[0, tau_max(step)]`` where the curriculum grows ``tau_max`` linearly from 0 to the horizon over
``curriculum_steps`` steps after an optional pretraining phase (``pretrain_steps``, all ``tau = 0``,
for fitting the terminal condition when it is not imposed exactly). A fraction
``terminal_fraction`` of every batch sits at ``tau = 0``. These settings, and those below, are the
fields of :class:`~neural_ras.neural.sampler_options.SamplerOptions`, written and checked there; the
sampler adds the domain, the horizon and the resolved ``band_level``.

Shapes: states ``(B, n)``, ``tau`` ``(B,)``, for ``n`` the domain's dimension.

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

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from neural_ras.neural.sampler_options import SamplerOptions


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
    """Uniform samples of ``(x, tau)`` on a domain box, drawn as ``options`` say.

    Attributes:
        lo, hi: the state domain, ``n`` entries each, ``lo < hi``.
        horizon: ``T > 0``, the largest time-to-go.
        options: the sampling settings (:class:`~neural_ras.neural.sampler_options.SamplerOptions`: batch size,
            curriculum, shares, band and pacing settings, seed), checked there; their focus box, if any, must
            be a non-empty sub-box of the domain with ``n`` entries, and the focus and band shares must
            leave at least one uniform point per batch.
        band_level: the options' ``band_level`` resolved to a finite number: the level ``V = band_level``
            the band share concentrates on (their number, or for ``auto`` the value's level of interest,
            :func:`~neural_ras.neural.residuals.level_of_interest`).
    """

    lo: Sequence[float]
    hi: Sequence[float]
    horizon: float
    options: SamplerOptions
    band_level: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "lo", tuple(float(v) for v in self.lo))
        object.__setattr__(self, "hi", tuple(float(v) for v in self.hi))
        if len(self.lo) != len(self.hi) or any(not a < b for a, b in zip(self.lo, self.hi)):
            raise ValueError(f"sampler domain needs lo < hi of equal length, got {list(self.lo)}, {list(self.hi)}")
        if not self.horizon > 0:
            raise ValueError(f"sampler horizon must be > 0, got {self.horizon}")
        if self.options.band_level != "auto" and self.band_level != self.options.band_level:
            raise ValueError(f"sampler band_level {self.band_level!r} must be the options' band_level "
                             f"{self.options.band_level!r} (only 'auto' is resolved)")
        self._check_focus()
        if self.focus_count + self.band_count >= self.options.batch_size:
            raise ValueError(
                f"focus_fraction {self.options.focus_fraction} + band_fraction {self.options.band_fraction} leave "
                f"no uniform point in a batch of {self.options.batch_size}"
            )

    def _check_focus(self) -> None:
        """The options' focus box, if any, is a non-empty sub-box of the domain."""
        focus_lo, focus_hi = self.options.focus_lo, self.options.focus_hi
        if focus_lo is None:
            return
        box = list(zip(focus_lo, focus_hi))
        if len(box) != len(self.lo) or any(not (lo <= a < b <= hi) for (a, b), lo, hi in zip(box, self.lo, self.hi)):
            raise ValueError(
                f"focus box lo {list(focus_lo)}, hi {list(focus_hi)} must be a non-empty sub-box of the "
                f"domain lo {list(self.lo)}, hi {list(self.hi)}"
            )

    @property
    def focus_count(self) -> int:
        """Points per batch drawn from the focus box."""
        return int(self.options.focus_fraction * self.options.batch_size)

    @property
    def band_count(self) -> int:
        """Points per batch chosen near ``V = band_level`` (the rest of :meth:`sample`'s batch)."""
        return int(self.options.band_fraction * self.options.batch_size)

    def pretraining(self, step: int) -> bool:
        """Whether ``step`` belongs to the terminal-condition pretraining phase."""
        return step < self.options.pretrain_steps

    def tau_max(self, step: int) -> float:
        """Largest time-to-go sampled at ``step``."""
        return self.horizon * curriculum_share(step, self.options.pretrain_steps, self.options.curriculum_steps)

    def generator(self, step: int, rank: int = 0, stream: int = 0) -> torch.Generator:
        """The CPU generator of ``(seed, rank, step)`` (independent streams for every triple; ``stream`` 1
        is the band candidates')."""
        key = [int(self.options.seed), int(rank), int(step)] + ([int(stream)] if stream else [])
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
        levels = self.options.pace_levels
        failing = (slab_rms > self.options.pace_tolerance).nonzero()
        learnt = int(failing[0]) if failing.numel() else levels
        return max(self.horizon * min(learnt + 1, levels) / levels, self.tau_max(step))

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
        levels, points = self.options.pace_levels, self.options.pace_points
        count = levels * points
        states = self._uniform(gen, count, self.lo, self.hi)
        slab = torch.arange(levels, dtype=torch.float64).repeat_interleave(points)
        tau = (slab + torch.rand(count, generator=gen, dtype=torch.float64)) * (self.horizon / levels)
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
        opts = self.options
        gen = self.generator(step, rank)
        count = opts.batch_size - self.band_count
        states, tau = self._domain_points(gen, count, self.tau_max(step) if tau_max is None else tau_max)
        tau[: int(opts.terminal_fraction * opts.batch_size)] = 0.0
        if self.focus_count:
            states[count - self.focus_count :] = self._uniform(gen, self.focus_count, opts.focus_lo, opts.focus_hi)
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
        leading = self.options.band_tau == "leading"
        bottom = max(0.0, top - self.options.band_tau_width * self.horizon) if leading else 0.0
        gen = self.generator(step, rank, stream=1)
        states, tau = self._domain_points(gen, self.options.band_pool * self.band_count, top, bottom)
        return states.to(device=device, dtype=dtype), tau.to(device=device, dtype=dtype)


def select_band(values: Tensor, level: float, count: int) -> Tensor:
    """Indices ``(count,)`` of the ``count`` entries of ``values (N,)`` closest to ``level``, in index order
    (ties broken by index, so the choice is deterministic)."""
    if not 0 <= count <= values.shape[0]:
        raise ValueError(f"cannot select {count} of {values.shape[0]} candidates")
    order = torch.sort((values - level).abs(), stable=True).indices[:count]
    return torch.sort(order).values
