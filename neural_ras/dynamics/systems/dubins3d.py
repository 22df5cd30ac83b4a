"""Dubins car ``x1' = v cos x3 + d1``, ``x2' = v sin x3 + d2``, ``x3' = u`` (the paper's VI-B)."""

from __future__ import annotations

import torch
from torch import Tensor

from neural_ras.dynamics.base import ControlAffineDynamics
from neural_ras.dynamics.enclosure import interval_cos, interval_sin
from neural_ras.validation import check_number


class Dubins3D(ControlAffineDynamics):
    """Constant-speed car with heading ``x3`` (periodic), turn rate ``|u| <= control_bound`` and
    a planar velocity disturbance ``|d_i| <= disturbance_bound``."""

    def __init__(self, speed: float = 1.0, control_bound: float = 1.0, disturbance_bound: float = 0.0) -> None:
        check_number("disturbance_bound", disturbance_bound, minimum=0)
        self.speed = float(check_number("speed", speed))
        d = [disturbance_bound] * 2 if disturbance_bound > 0 else []
        super().__init__(3, [-control_bound], [control_bound], [-v for v in d], d, periodic_dims=[2])

    def drift(self, states: Tensor) -> Tensor:
        heading = states[..., 2]
        return torch.stack(
            [self.speed * torch.cos(heading), self.speed * torch.sin(heading), torch.zeros_like(heading)], dim=-1
        )

    constant_input_matrices = True

    def drift_enclosure(self, lo: Tensor, hi: Tensor) -> tuple[Tensor, Tensor]:
        """``(v cos x3, v sin x3, 0)`` over the heading interval (:func:`interval_cos`, :func:`interval_sin`;
        ``v >= 0`` scales both ends)."""
        clo, chi = interval_cos(lo[..., 2], hi[..., 2])
        slo, shi = interval_sin(lo[..., 2], hi[..., 2])
        zero = torch.zeros_like(clo)
        return (torch.stack([self.speed * clo, self.speed * slo, zero], -1),
                torch.stack([self.speed * chi, self.speed * shi, zero], -1))

    def control_matrix(self, states: Tensor) -> Tensor:
        g = states.new_zeros(*states.shape, 1)
        g[..., 2, 0] = 1.0
        return g

    def disturbance_matrix(self, states: Tensor) -> Tensor:
        g = states.new_zeros(*states.shape, self.disturbance_dim)
        if self.disturbance_dim:
            g[..., 0, 0] = 1.0
            g[..., 1, 1] = 1.0
        return g

    def dynamics(self, states: Tensor, controls: Tensor, disturbances: Tensor | None = None) -> Tensor:
        """``(v cos x3 + d1, v sin x3 + d2, u)`` directly (same values as the generic
        ``f + G_u u + G_d d``)."""
        heading = states[..., 2]
        vx = self.speed * torch.cos(heading)
        vy = self.speed * torch.sin(heading)
        if disturbances is not None and self.disturbance_dim:
            vx = vx + disturbances[..., 0]
            vy = vy + disturbances[..., 1]
        return torch.stack([vx, vy, controls[..., 0]], dim=-1)
