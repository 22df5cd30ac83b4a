"""1D cart ``x' = x + u + d``, ``u in [-u_max, u_max]``, ``d in [-d_max, d_max]`` (the paper's running
example, with an optional disturbance)."""

from __future__ import annotations

from torch import Tensor

from neural_ras.dynamics.base import ControlAffineDynamics


class Cart1D(ControlAffineDynamics):
    """``x' = x + u + d``: unstable at 0, robustly stabilizable exactly on ``|x| < u_max - d_max``.

    ``disturbance_bound = 0`` (default) is the paper's cart, without a disturbance input.
    """

    def __init__(self, control_bound: float = 1.0, disturbance_bound: float = 0.0) -> None:
        if disturbance_bound < 0:
            raise ValueError(f"disturbance_bound must be >= 0, got {disturbance_bound}")
        d = [disturbance_bound] if disturbance_bound > 0 else []
        super().__init__(1, [-control_bound], [control_bound], [-v for v in d], d)

    def drift(self, states: Tensor) -> Tensor:
        return states.clone()

    constant_input_matrices = True

    def drift_enclosure(self, lo: Tensor, hi: Tensor) -> tuple[Tensor, Tensor]:
        """``f(x) = x`` is increasing: ``[lo, hi]``."""
        return lo.clone(), hi.clone()

    def control_matrix(self, states: Tensor) -> Tensor:
        return states.new_ones(*states.shape, 1)

    def disturbance_matrix(self, states: Tensor) -> Tensor:
        return states.new_ones(*states.shape, self.disturbance_dim)
