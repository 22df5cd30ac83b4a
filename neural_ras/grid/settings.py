"""The grid solver's numerical settings, validated on construction, with hj_reachability's presets."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import torch

from neural_ras.dtypes import dtype_name, torch_dtype
from neural_ras.grid.hamiltonian import DISSIPATIONS
from neural_ras.grid.schemes import get_scheme
from neural_ras.grid.time_integration import check_rk_order
from neural_ras.validation import check_device

ACCURACY_PRESETS: dict[str, tuple[str, int]] = {
    "low": ("upwind1", 1),
    "medium": ("eno2", 2),
    "high": ("weno3", 3),
    "very_high": ("weno5", 3),
}

RCLVF_CONVERGENCE: tuple[str, ...] = ("read", "grid")
"""The R-CLVF's convergence regions (``SolverSettings.rclvf_convergence``)."""


def _finite_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


@dataclass(frozen=True)
class SolverSettings:
    """Numerical settings of the grid solver (validated on construction): what a solve computes. How it runs
    (threads, compilation, the compile cache) is a :class:`~neural_ras.runtime.Runtime`'s.

    Attributes:
        accuracy: preset for ``(scheme, rk_order)``: ``low`` (upwind1, 1), ``medium`` (eno2, 2),
            ``high`` (weno3, 3), ``very_high`` (weno5, 3).
        scheme, rk_order: override the preset's spatial scheme / TVD-RK order.
        dissipation: Lax-Friedrichs ``"global"`` (max over the grid) or ``"local"`` (per node).
        cfl: CFL number in ``(0, 1]``.
        dtype: ``"float64"`` or ``"float32"`` (a torch dtype is accepted and stored by name).
        device: torch device string (``"cpu"``, ``"cuda"``, ...).
        convergence_tol: sup-norm change per unit time below which converged kinds stop.
        max_horizon: the longest time-to-go a converged kind may run.
        divergence_cap: R-CLVF values reaching it are frozen there (outside ``D_gamma``).
        rclvf_convergence: where a problem's R-CLVF (:func:`neural_ras.ground_truth.solve_value`) is tested
            for convergence: ``"read"`` (default) on the nodes the RAS run reads, the band of levels from the
            ``I_M`` level to the largest value over the last target and the nodes within two cells of it
            (:class:`neural_ras.grid.rclvf.ReadRegion`); ``"grid"`` on every node below the divergence cap.
        offset_margin: the numerical allowance added to a computed R-CLVF offset, ``a = min V_0 +
            offset_margin`` (see :func:`neural_ras.grid.rclvf.solve_rclvf`); None uses
            ``OFFSET_MARGIN_CELLS`` times the grid resolution of ``l``. Not used when the offset is given.
        chain_margin_cells: robust mode's chained targets (:mod:`neural_ras.chaining`) ask the next
            value ``W`` for ``W(x) <= -m(x)`` with ``m(x) = chain_margin_cells * sum_d |dW/dx_d(x)| h_d``
            (plus 1e-6): the value change across that many grid cells.
        control_reserve: robust mode's chained and finish values are solved for a controller with
            ``1 - control_reserve`` of its control box (shrunk about its centre,
            :func:`neural_ras.dynamics.with_control_reserve`); the ACS then has the rest in reserve, so on
            a value's zero level the best real control still lowers it at ``control_reserve * |a| u_max``
            instead of exactly 0, slack that absorbs the held step's and the grid's errors. None: 0.1 on a
            problem with a disturbance input, 0 without one
            (:func:`neural_ras.dynamics.resolved_control_reserve`).
    """

    accuracy: str = "very_high"
    scheme: str | None = None
    rk_order: int | None = None
    dissipation: str = "global"
    cfl: float = 0.75
    dtype: str = "float64"
    device: str = "cpu"
    convergence_tol: float = 1e-4
    max_horizon: float = 100.0
    divergence_cap: float = 100.0
    rclvf_convergence: str = "read"
    offset_margin: float | None = None
    chain_margin_cells: float = 1.0
    control_reserve: float | None = None

    def __post_init__(self) -> None:
        if isinstance(self.dtype, torch.dtype):
            object.__setattr__(self, "dtype", dtype_name(self.dtype))
        if self.accuracy not in ACCURACY_PRESETS:
            raise ValueError(f"unknown accuracy {self.accuracy!r}; expected one of {list(ACCURACY_PRESETS)}")
        if self.scheme is not None:
            get_scheme(self.scheme)
        if self.rk_order is not None:
            check_rk_order(self.rk_order)
        if self.dissipation not in DISSIPATIONS:
            raise ValueError(f"unknown dissipation {self.dissipation!r}; expected one of {list(DISSIPATIONS)}")
        if not (_finite_number(self.cfl) and 0 < self.cfl <= 1):
            raise ValueError(f"cfl must be a number in (0, 1], got {self.cfl!r}")
        dtype_name(self.dtype)
        object.__setattr__(self, "device", check_device("SolverSettings.device", self.device))
        for name in ("convergence_tol", "max_horizon", "divergence_cap"):
            value = getattr(self, name)
            if not (_finite_number(value) and value > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
        if self.rclvf_convergence not in RCLVF_CONVERGENCE:
            raise ValueError(f"unknown rclvf_convergence {self.rclvf_convergence!r}; expected one of "
                             f"{list(RCLVF_CONVERGENCE)}")
        margin = self.offset_margin
        if margin is not None and not (_finite_number(margin) and margin >= 0):
            raise ValueError(f"offset_margin must be a finite number >= 0 or None, got {margin!r}")
        if not (_finite_number(self.chain_margin_cells) and self.chain_margin_cells >= 0):
            raise ValueError(f"chain_margin_cells must be a finite number >= 0, got {self.chain_margin_cells!r}")
        reserve = self.control_reserve
        if reserve is not None and not (_finite_number(reserve) and 0 <= reserve < 1):
            raise ValueError(f"control_reserve must be a number in [0, 1) or None (set by the disturbance), "
                             f"got {reserve!r}")

    @property
    def resolved_scheme(self) -> str:
        """The spatial scheme used (override or preset)."""
        return self.scheme if self.scheme is not None else ACCURACY_PRESETS[self.accuracy][0]

    @property
    def resolved_rk_order(self) -> int:
        """The TVD-RK order used (override or preset)."""
        return self.rk_order if self.rk_order is not None else ACCURACY_PRESETS[self.accuracy][1]

    @property
    def torch_dtype(self) -> torch.dtype:
        return torch_dtype(self.dtype)

    def to_json(self) -> dict[str, Any]:
        """The settings as a JSON-ready dict (the constructor's arguments)."""
        return asdict(self)
