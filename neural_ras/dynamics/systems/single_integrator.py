"""n-D single integrator ``x' = u``, ``u`` in the box ``[-u_max, u_max]^n``."""

from __future__ import annotations

import torch
from torch import Tensor

from neural_ras.dynamics.base import ControlAffineDynamics


class SingleIntegrator(ControlAffineDynamics):
    """``x' = u`` in ``n`` dimensions, each control in ``[-control_bound, control_bound]``.

    With ``n = 1`` the reach value of ``{|x| <= rho}`` over horizon ``T`` is
    ``max(|x| - control_bound * T, 0) - rho`` (closed form used by the convergence tests).
    """

    def __init__(self, dim: int = 1, control_bound: float = 1.0) -> None:
        super().__init__(dim, [-control_bound] * dim, [control_bound] * dim)

    def drift(self, states: Tensor) -> Tensor:
        return torch.zeros_like(states)

    constant_input_matrices = True

    def drift_enclosure(self, lo: Tensor, hi: Tensor) -> tuple[Tensor, Tensor]:
        """``f = 0``."""
        return torch.zeros_like(lo), torch.zeros_like(hi)

    def control_matrix(self, states: Tensor) -> Tensor:
        eye = torch.eye(self.state_dim, dtype=states.dtype, device=states.device)
        return eye.expand(*states.shape[:-1], self.state_dim, self.state_dim)
