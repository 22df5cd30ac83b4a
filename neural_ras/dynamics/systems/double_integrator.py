"""Double integrator ``x1' = x2 + d``, ``x2' = u`` (the paper's section VI-A)."""

from __future__ import annotations

import torch
from torch import Tensor

from neural_ras.dynamics.base import ControlAffineDynamics
from neural_ras.validation import check_number


class DoubleIntegrator(ControlAffineDynamics):
    """``x1' = x2 + d``, ``x2' = u``, ``|u| <= control_bound``, ``|d| <= disturbance_bound``.

    ``disturbance_bound = 0`` gives the undisturbed problems 1 and 2 (no disturbance input).
    """

    def __init__(self, control_bound: float = 1.0, disturbance_bound: float = 0.0) -> None:
        check_number("disturbance_bound", disturbance_bound, minimum=0)
        d = [disturbance_bound] if disturbance_bound > 0 else []
        super().__init__(2, [-control_bound], [control_bound], [-v for v in d], d)

    def drift(self, states: Tensor) -> Tensor:
        return torch.stack([states[..., 1], torch.zeros_like(states[..., 0])], dim=-1)

    constant_input_matrices = True

    def drift_enclosure(self, lo: Tensor, hi: Tensor) -> tuple[Tensor, Tensor]:
        """``f(x) = (x2, 0)``: ``([lo2, hi2], [0, 0])``."""
        zero = torch.zeros_like(lo[..., 0])
        return torch.stack([lo[..., 1], zero], -1), torch.stack([hi[..., 1], zero], -1)

    def control_matrix(self, states: Tensor) -> Tensor:
        g = states.new_zeros(*states.shape, 1)
        g[..., 1, 0] = 1.0
        return g

    def disturbance_matrix(self, states: Tensor) -> Tensor:
        g = states.new_zeros(*states.shape, self.disturbance_dim)
        if self.disturbance_dim:
            g[..., 0, 0] = 1.0
        return g

    def dynamics(self, states: Tensor, controls: Tensor, disturbances: Tensor | None = None) -> Tensor:
        """``(x2 + d, u)`` directly (same values as the generic ``f + G_u u + G_d d``)."""
        velocity = states[..., 1]
        if disturbances is not None and self.disturbance_dim:
            velocity = velocity + disturbances[..., 0]
        return torch.stack([velocity, controls[..., 0]], dim=-1)
