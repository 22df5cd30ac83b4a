"""The ``sampler`` section of the training config: the settings of
:class:`~neural_ras.neural.collocation.CollocationSampler` (everything but the domain and the horizon,
which come from the problem and the value), each default written once, here.

``band_level`` may be ``auto``: the value's level of interest
(:func:`~neural_ras.neural.residuals.level_of_interest`), resolved by the training module. The checks
here need no domain; the focus box's place in the domain and the share left to uniform points are
checked by the sampler itself.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from neural_ras.neural.options import check_choice
from neural_ras.validation import check_number, check_numbers, is_number

BAND_TAUS = ("uniform", "leading")
CURRICULA = ("linear", "residual")


def _share(label: str, value: object) -> None:
    """A batch share in ``[0, 1)``."""
    if not (is_number(value) and 0.0 <= value < 1.0):
        raise ValueError(f"{label} must be in [0, 1), got {value!r}")


@dataclass(frozen=True)
class SamplerOptions:
    """Collocation sampling (:mod:`neural_ras.neural.collocation`).

    ``batch_size`` points per step and rank; ``tau_max`` grows to the horizon over ``curriculum_steps``
    after ``pretrain_steps`` at ``tau = 0``; ``terminal_fraction`` of a batch at ``tau = 0``; ``seed``.
    Importance shares (a batch stays a function of ``(seed, rank, step)`` and the network):
    ``focus_fraction`` drawn in the box ``[focus_lo, focus_hi]``; ``band_fraction`` chosen near
    ``V = band_level`` (``auto``: the value's level of interest) as the closest of ``band_pool`` x as many
    uniform candidates, their ``tau`` uniform or, with ``band_tau=leading``, in the curriculum's leading slab
    of width ``band_tau_width`` T. ``curriculum``: ``linear`` or ``residual`` (paced by the RMS residual on
    ``pace_levels`` slabs of ``pace_points`` probes each, a slab learnt below ``pace_tolerance``).
    """

    batch_size: int = 4096
    curriculum_steps: int = 1000
    pretrain_steps: int = 0
    terminal_fraction: float = 0.0
    seed: int = 0
    focus_lo: Sequence[float] | None = None
    focus_hi: Sequence[float] | None = None
    focus_fraction: float = 0.0
    band_fraction: float = 0.0
    band_pool: int = 4
    band_level: float | str = "auto"
    band_tau: str = "uniform"
    band_tau_width: float = 0.1
    curriculum: str = "linear"
    pace_levels: int = 8
    pace_points: int = 64
    pace_tolerance: float = 0.05

    def __post_init__(self) -> None:
        check_number("sampler.batch_size", self.batch_size, minimum=1, integer=True)
        check_number("sampler.curriculum_steps", self.curriculum_steps, minimum=0, integer=True)
        check_number("sampler.pretrain_steps", self.pretrain_steps, minimum=0, integer=True)
        check_number("sampler.seed", self.seed, integer=True)
        for key in ("terminal_fraction", "focus_fraction", "band_fraction"):
            _share(f"sampler.{key}", getattr(self, key))
        self._check_focus()
        check_number("sampler.band_pool", self.band_pool, minimum=1, integer=True)
        if self.band_level != "auto" and not (is_number(self.band_level) and math.isfinite(self.band_level)):
            raise ValueError(f"sampler.band_level must be 'auto' or a finite number, got {self.band_level!r}")
        check_choice("sampler.band_tau", self.band_tau, BAND_TAUS)
        width = check_number("sampler.band_tau_width", self.band_tau_width, minimum=0, strict_minimum=True)
        if width > 1:
            raise ValueError(f"sampler.band_tau_width must be in (0, 1], got {width!r}")
        check_choice("sampler.curriculum", self.curriculum, CURRICULA)
        check_number("sampler.pace_levels", self.pace_levels, minimum=1, integer=True)
        check_number("sampler.pace_points", self.pace_points, minimum=1, integer=True)
        check_number("sampler.pace_tolerance", self.pace_tolerance, minimum=0, strict_minimum=True)

    def _check_focus(self) -> None:
        if (self.focus_lo is None) != (self.focus_hi is None):
            raise ValueError("sampler focus needs both focus_lo and focus_hi (or neither)")
        if self.focus_lo is None:
            if self.focus_fraction != 0.0:
                raise ValueError(f"sampler.focus_fraction {self.focus_fraction} needs a focus box "
                                 "(sampler.focus_lo, sampler.focus_hi)")
            return
        check_numbers("sampler.focus_lo", self.focus_lo)
        check_numbers("sampler.focus_hi", self.focus_hi, length=len(self.focus_lo))
