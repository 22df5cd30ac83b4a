"""The settings of Algorithm 1: step, sub-steps, sampling and disturbance policies, seeds, the
stabilize budget, dtype and threads, and the admissible control sets' own settings."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

from neural_ras.acs import SAMPLING_POLICIES, ACSSettings
from neural_ras.dtypes import torch_dtype
from neural_ras.validation import check_device, check_number

DISTURBANCE_POLICIES: tuple[str, ...] = ("worst_case", "uniform", "bang_bang", "zero")
MAX_SUBSTEPS = 1000
"""RK4 sub-steps per held step above this are refused (a typo, not a setting: 1000 sub-steps of a
0.01 s step already resolve 10 us)."""


@dataclass(frozen=True)
class PropagationSettings:
    """Settings of Algorithm 1.

    Attributes:
        delta: sample-and-hold step in seconds; None uses ``problem.frame_dt``. Every reach and
            avoid time must be a multiple of it.
        substeps: RK4 sub-steps per held step (the obstacles are checked at each).
        sampling: ACS sampling policy, see :func:`neural_ras.acs.sample` (``uniform`` is the paper's).
        disturbance: realised disturbance: ``worst_case`` (the ``d*`` of the active value, as in
            Algorithm 1: the first in-band value among primary, windowed avoid, forever avoid, else
            the primary), ``uniform`` (random in the box), ``bang_bang`` (a random box corner each
            step), ``zero``.
        stabilize_budget: seconds allowed in the stabilize-avoid block before BUDGET_EXHAUSTED.
        seed: seed of the control sampling.
        disturbance_seed: seed of random disturbances (None: ``seed``).
        im_refine: ``I_M``'s level is computed on the problem grid refined by this factor per dim.
        dtype, device: where the propagation runs.
        num_threads: torch intra-op CPU threads while the loop runs (restored after); None leaves
            torch's setting. The per-step tensors are small, and on a busy machine one thread is
            often much faster than several (see BENCHMARKS.md).
        acs: the band and tolerances of the ACS.
    """

    delta: float | None = None
    substeps: int = 2
    sampling: str = "uniform"
    disturbance: str = "worst_case"
    stabilize_budget: float = 30.0
    seed: int = 0
    disturbance_seed: int | None = None
    im_refine: int = 2
    dtype: str = "float64"
    device: str = "cpu"
    num_threads: int | None = None
    acs: ACSSettings = field(default_factory=ACSSettings)

    def __post_init__(self) -> None:
        check_number("PropagationSettings.delta", self.delta, minimum=0, strict_minimum=True, allow_none=True)
        check_number("PropagationSettings.substeps", self.substeps, minimum=1, maximum=MAX_SUBSTEPS, integer=True)
        if self.sampling not in SAMPLING_POLICIES:
            raise ValueError(f"unknown sampling {self.sampling!r}; expected one of {SAMPLING_POLICIES}")
        if self.disturbance not in DISTURBANCE_POLICIES:
            raise ValueError(f"unknown disturbance {self.disturbance!r}; expected one of {DISTURBANCE_POLICIES}")
        check_number("PropagationSettings.stabilize_budget", self.stabilize_budget, minimum=0, strict_minimum=True)
        check_number("PropagationSettings.seed", self.seed, integer=True)
        check_number("PropagationSettings.disturbance_seed", self.disturbance_seed, integer=True, allow_none=True)
        check_number("PropagationSettings.im_refine", self.im_refine, minimum=1, integer=True)
        check_number("PropagationSettings.num_threads", self.num_threads, minimum=1, integer=True, allow_none=True)
        torch_dtype(self.dtype)
        object.__setattr__(self, "device", check_device("PropagationSettings.device", self.device))
        if not isinstance(self.acs, ACSSettings):
            raise ValueError(f"PropagationSettings.acs must be an ACSSettings, got {type(self.acs).__name__}")

    def to_json(self) -> dict[str, Any]:
        """The settings as a JSON-ready dict (the constructor's arguments, ``acs`` nested)."""
        return asdict(self)
