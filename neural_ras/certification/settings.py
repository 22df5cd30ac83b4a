"""The settings of a certified run: the tolerances of the grid cross-check and the finish rule, how its
networks are driven (sampling buffer, stabilize rate), and the robustness re-runs."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

from neural_ras.metrics import ERROR_BAND
from neural_ras.propagation.im_level import IM_REFINE
from neural_ras.propagation.policies import check_policy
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
    im_refine: int = IM_REFINE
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


@dataclass(frozen=True)
class NeuralRunSettings:
    """How a certified run's networks are driven (:mod:`neural_ras.certification.neural_runs`); neither decides
    membership, so both are sound for any value.

    Attributes:
        margin_factor: the sampling buffer (:class:`~neural_ras.certification.neural_runs.NeuralMargin`):
            ``ras.acs.band_lower`` and ``sample_margin`` raised to ``K = margin_factor * max |V_net - V_grid| /
            w_net`` on the nodes with ``|V_grid| < margin_band``, so sampling aims the networks' worst value error
            inside their level sets (``>= 0``; None: no buffer, ``ras.acs.*`` as given).
        margin_band: ``> 0``, the verification band that error is measured on.
        stabilize_rate: the neural stabilize ACS demands ``dV/ds < -rate * hat_gamma * V`` of the network's
            R-CLVF (:func:`~neural_ras.certification.neural_runs.neural_problem`): a rate below 1 absorbs the
            network's gradient error; acceptance needs the grid's ``I_M`` and every check on the way (``>= 0``).
    """

    margin_factor: float | None = 1.0
    margin_band: float = ERROR_BAND
    stabilize_rate: float = 0.5

    def __post_init__(self) -> None:
        check_number("neural.margin_factor", self.margin_factor, minimum=0, allow_none=True)
        check_number("neural.margin_band", self.margin_band, minimum=0, strict_minimum=True)
        check_number("neural.stabilize_rate", self.stabilize_rate, minimum=0)


@dataclass(frozen=True)
class RobustnessSettings:
    """Re-runs of the accepted states under random disturbances (:mod:`neural_ras.certification.robustness`):
    ``seeds`` disturbance seeds (0: none) of each of the disturbance ``policies``."""

    seeds: int = 0
    policies: tuple[str, ...] = ("uniform", "bang_bang")

    def __post_init__(self) -> None:
        check_number("robustness.seeds", self.seeds, minimum=0, integer=True)
        if isinstance(self.policies, str) or not all(isinstance(p, str) for p in self.policies):
            raise ValueError(f"robustness.policies must be a list of disturbance policy names, got {self.policies!r}")
        for policy in self.policies:
            try:
                check_policy(policy)
            except ValueError as err:
                raise ValueError(f"robustness.policies must be a list of disturbance policy names: {err}") from None
        object.__setattr__(self, "policies", tuple(self.policies))
