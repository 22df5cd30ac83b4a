"""Stateless collocation sampling with a time curriculum driven by the global step.

Every batch is a pure function of ``(seed, rank, step)``: nothing is stored between calls, so a run
resumed from a checkpoint draws exactly the points an uninterrupted run would, and each DDP rank
draws its own points. States are uniform over the domain box; time-to-go ``tau`` is uniform on
``[0, tau_max(step)]`` where the curriculum grows ``tau_max`` linearly from 0 to the horizon over
``curriculum_steps`` steps after an optional pretraining phase (``pretrain_steps``, all ``tau = 0``,
for fitting the terminal condition when it is not imposed exactly). A fraction
``terminal_fraction`` of every batch sits at ``tau = 0``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor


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
    """

    lo: Sequence[float]
    hi: Sequence[float]
    horizon: float
    batch_size: int
    curriculum_steps: int = 0
    pretrain_steps: int = 0
    terminal_fraction: float = 0.0
    seed: int = 0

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

    def pretraining(self, step: int) -> bool:
        """Whether ``step`` belongs to the terminal-condition pretraining phase."""
        return step < self.pretrain_steps

    def tau_max(self, step: int) -> float:
        """Largest time-to-go sampled at ``step``."""
        if self.pretraining(step):
            return 0.0
        if self.curriculum_steps == 0:
            return self.horizon
        return self.horizon * min(1.0, (step - self.pretrain_steps + 1) / self.curriculum_steps)

    def generator(self, step: int, rank: int = 0) -> torch.Generator:
        """The CPU generator of ``(seed, rank, step)`` (independent streams for every triple)."""
        state = np.random.SeedSequence([int(self.seed), int(rank), int(step)]).generate_state(2, dtype=np.uint32)
        return torch.Generator().manual_seed(int(state[0]) << 32 | int(state[1]))

    def sample(
        self, step: int, rank: int = 0, device: torch.device | str | None = None, dtype: torch.dtype = torch.float32
    ) -> tuple[Tensor, Tensor]:
        """``(states (B, n), tau (B,))`` for ``step`` on ``rank``; the first ``terminal_fraction``
        share of the batch has ``tau = 0``."""
        gen = self.generator(step, rank)
        n = len(self.lo)
        lo = torch.tensor(self.lo, dtype=torch.float64)
        hi = torch.tensor(self.hi, dtype=torch.float64)
        states = lo + (hi - lo) * torch.rand(self.batch_size, n, generator=gen, dtype=torch.float64)
        tau = self.tau_max(step) * torch.rand(self.batch_size, generator=gen, dtype=torch.float64)
        tau[: int(self.terminal_fraction * self.batch_size)] = 0.0
        return states.to(device=device, dtype=dtype), tau.to(device=device, dtype=dtype)
