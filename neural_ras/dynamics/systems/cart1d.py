"""1D cart ``x' = x + u``, ``u in [-u_max, u_max]`` (the paper's running example)."""

from __future__ import annotations

from torch import Tensor

from neural_ras.dynamics.base import ControlAffineDynamics


class Cart1D(ControlAffineDynamics):
    """``x' = x + u``: unstable at 0, stabilizable exactly on ``|x| < u_max``."""

    def __init__(self, control_bound: float = 1.0) -> None:
        super().__init__(1, [-control_bound], [control_bound])

    def drift(self, states: Tensor) -> Tensor:
        return states.clone()

    def control_matrix(self, states: Tensor) -> Tensor:
        return states.new_ones(*states.shape, 1)
