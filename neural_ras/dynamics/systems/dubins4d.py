"""Dubins car with speed as a state: ``x' = v cos theta``, ``y' = v sin theta``, ``theta' = u1``,
``v' = u2 + d`` (OptimizedDP's ``DubinsCar4D`` with its acceleration disturbance)."""

from __future__ import annotations

import torch
from torch import Tensor

from neural_ras.dynamics.base import ControlAffineDynamics
from neural_ras.dynamics.enclosure import interval_cos, interval_product, interval_sin
from neural_ras.validation import check_number


class Dubins4D(ControlAffineDynamics):
    """Car with state ``(x, y, theta, v)``: heading ``theta`` (dim 2, periodic) and signed speed ``v``
    (dim 3, negative when reversing), turn rate ``|u1| <= turn_rate_bound``, acceleration
    ``|u2| <= acceleration_bound`` and an additive acceleration disturbance ``|d| <= disturbance_bound``.

    Controls ``(u1, u2)`` and disturbance ``(d,)``; ``disturbance_bound = 0`` gives a system without a
    disturbance input (``k = 0``). The drift ``(v cos theta, v sin theta, 0, 0)`` grows with ``|v|``, so
    :meth:`max_speed` over a grid is bounded by the grid's largest ``|v|``.
    """

    def __init__(
        self, turn_rate_bound: float = 1.0, acceleration_bound: float = 1.0, disturbance_bound: float = 0.25
    ) -> None:
        check_number("turn_rate_bound", turn_rate_bound, minimum=0, strict_minimum=True)
        check_number("acceleration_bound", acceleration_bound, minimum=0, strict_minimum=True)
        check_number("disturbance_bound", disturbance_bound, minimum=0)
        u = [float(turn_rate_bound), float(acceleration_bound)]
        d = [float(disturbance_bound)] if disturbance_bound > 0 else []
        super().__init__(4, [-b for b in u], u, [-b for b in d], d, periodic_dims=[2])

    def drift(self, states: Tensor) -> Tensor:
        heading, speed = states[..., 2], states[..., 3]
        zero = torch.zeros_like(heading)
        return torch.stack([speed * torch.cos(heading), speed * torch.sin(heading), zero, zero], dim=-1)

    constant_input_matrices = True

    def drift_enclosure(self, lo: Tensor, hi: Tensor) -> tuple[Tensor, Tensor]:
        """``(v cos theta, v sin theta, 0, 0)``: interval products of the speed's and the heading's ranges."""
        clo, chi = interval_cos(lo[..., 2], hi[..., 2])
        slo, shi = interval_sin(lo[..., 2], hi[..., 2])
        xlo, xhi = interval_product(lo[..., 3], hi[..., 3], clo, chi)
        ylo, yhi = interval_product(lo[..., 3], hi[..., 3], slo, shi)
        zero = torch.zeros_like(clo)
        return torch.stack([xlo, ylo, zero, zero], -1), torch.stack([xhi, yhi, zero, zero], -1)

    def control_matrix(self, states: Tensor) -> Tensor:
        g = states.new_zeros(*states.shape, 2)
        g[..., 2, 0] = 1.0
        g[..., 3, 1] = 1.0
        return g

    def disturbance_matrix(self, states: Tensor) -> Tensor:
        g = states.new_zeros(*states.shape, self.disturbance_dim)
        if self.disturbance_dim:
            g[..., 3, 0] = 1.0
        return g

    def dynamics(self, states: Tensor, controls: Tensor, disturbances: Tensor | None = None) -> Tensor:
        """``(v cos theta, v sin theta, u1, u2 + d)`` directly (same values as the generic
        ``f + G_u u + G_d d``)."""
        heading, speed = states[..., 2], states[..., 3]
        accel = controls[..., 1]
        if disturbances is not None and self.disturbance_dim:
            accel = accel + disturbances[..., 0]
        return torch.stack([speed * torch.cos(heading), speed * torch.sin(heading), controls[..., 0], accel], dim=-1)
