"""The tolerances of the grid cross-check and the finish rule of a certified run."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

from neural_ras.validation import check_number

FINISH_RULES: tuple[str, ...] = ("grid", "neural")


@dataclass(frozen=True)
class CertificationSettings:
    """Tolerances of the grid cross-check (see :mod:`neural_ras.certification`).

    Attributes:
        cells: ``>= 0``, the local tolerance in cells: ``tol(x) = cells * sum_d |dV/dx_d(x)| h_d + abs_tol``.
        abs_tol: ``>= 0``, an absolute floor of the tolerance (rounding of level-riding trajectories).
        im_refine: the grid ``I_M`` level ``l*_grid`` is computed (:func:`compute_im_level`) on the
            problem grid refined this many times per dim (``>= 1``).
        finish: ``"grid"`` (the grid's ``I_M`` test finishes a state) or ``"neural"`` (the neural
            ``I_M`` test finishes it and the grid removes the unconfirmed ones), see :mod:`neural_ras.certification`.
    """

    cells: float = 1.0
    abs_tol: float = 1e-6
    im_refine: int = 2
    finish: str = "grid"

    def __post_init__(self) -> None:
        for name in ("cells", "abs_tol"):
            check_number(f"CertificationSettings.{name}", getattr(self, name), minimum=0)
        check_number("CertificationSettings.im_refine", self.im_refine, minimum=1, integer=True)
        if self.finish not in FINISH_RULES:
            raise ValueError(f"CertificationSettings.finish must be one of {FINISH_RULES}, got {self.finish!r}")

    @property
    def run_im_level(self) -> float | None:
        """The ``im_level`` the certified :func:`propagate` runs with: ``-inf`` for ``finish = "grid"``
        (no neural ``I_M`` test; :class:`GridFinishCheck` accepts), None (the neural ``l*``) for ``"neural"``."""
        return -math.inf if self.finish == "grid" else None

    def to_json(self) -> dict[str, Any]:
        """The settings as a JSON-ready dict (the constructor's arguments)."""
        return asdict(self)
