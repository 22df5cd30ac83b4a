"""Closed-form value functions of the 1D cart ``x' = x + u``, ``|u| <= 1`` (docs/architecture.md, "Closed forms"),
implementing the ValueFunction protocol, for the ACS / propagation / controller tests.

With ``z = |x|`` and value time ``t = -T <= 0``:
* reach ``{z <= rho}``: ``V = max(1 - (1 - z) e^T, 0) - rho`` for ``z < 1``, ``z - rho`` for ``z >= 1``;
* avoid ``c = z - 1``: ``V = z - 1`` for ``z <= 1``, ``(z - 1) e^T`` for ``z > 1`` (forever: capped);
* R-CLVF with ``h = z``: ``V = z`` for ``z <= 1/(1+gamma)``, ``K (1 - z)^(-gamma)`` up to ``z < 1``,
  divergent (the cap) for ``z >= 1``.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor


class _ClosedForm:
    """``value``, ``gradients`` and ``evaluate`` from one ``_parts(states, t) -> (V, dV/dx, dV/dt)``."""

    def _parts(self, states: Tensor, t: float) -> tuple[Tensor, Tensor, Tensor]:
        raise NotImplementedError

    def value(self, states: Tensor, t: float) -> Tensor:
        return self._parts(states, t)[0]

    def gradients(self, states: Tensor, t: float) -> tuple[Tensor, Tensor]:
        _, gx, gt = self._parts(states, t)
        return gx, gt

    def evaluate(self, states: Tensor, t: float) -> tuple[Tensor, Tensor, Tensor]:
        return self._parts(states, t)


class CartReach(_ClosedForm):
    kind = "reach"

    def __init__(self, rho: float, horizon: float):
        self.rho, self.horizon, self.meta = rho, horizon, {}

    def _parts(self, states: Tensor, t: float) -> tuple[Tensor, Tensor, Tensor]:
        x = states[:, 0]
        z = x.abs()
        e = math.exp(-t)
        inner = 1 - (1 - z) * e
        value = torch.where(z < 1, inner.clamp_min(0.0), z) - self.rho
        dz = torch.where(z < 1, torch.where(inner > 0, torch.full_like(z, e), torch.zeros_like(z)), torch.ones_like(z))
        dt = torch.where((z < 1) & (inner > 0), (1 - z) * e, torch.zeros_like(z))
        return value, (dz * torch.sign(x)).unsqueeze(-1), dt


class CartAvoid(_ClosedForm):
    """Finite avoid of ``|x| >= 1`` (``horizon`` finite) or avoid forever (``horizon = inf``, capped)."""

    def __init__(self, horizon: float, cap: float = 10.0):
        self.horizon, self.cap, self.meta = horizon, cap, {}
        self.kind = "avoid_forever" if math.isinf(horizon) else "avoid"

    def _parts(self, states: Tensor, t: float) -> tuple[Tensor, Tensor, Tensor]:
        x = states[:, 0]
        z = x.abs()
        if math.isinf(self.horizon):
            value = torch.where(z <= 1, z - 1, torch.full_like(z, self.cap))
            dz = torch.where(z <= 1, torch.ones_like(z), torch.zeros_like(z))
            return value, (dz * torch.sign(x)).unsqueeze(-1), torch.zeros_like(z)
        e = math.exp(-t)
        value = torch.where(z <= 1, z - 1, (z - 1) * e)
        dz = torch.where(z <= 1, torch.ones_like(z), torch.full_like(z, e))
        dt = torch.where(z <= 1, torch.zeros_like(z), -(z - 1) * e)
        return value, (dz * torch.sign(x)).unsqueeze(-1), dt


class CartRCLVF:
    kind = "rclvf"
    horizon = math.inf

    def __init__(self, gamma: float, cap: float = 50.0):
        self.gamma = gamma
        self.k = (gamma / (1 + gamma)) ** gamma / (1 + gamma)
        self.meta = {"gamma": gamma, "a": 0.0, "divergence_cap": cap}
        self.cap = cap

    def _parts(self, states: Tensor) -> tuple[Tensor, Tensor]:
        x = states[:, 0]
        z = x.abs()
        g = self.gamma
        outer = (z > 1 / (1 + g)) & (z < 1)
        one_minus = (1 - z).clamp_min(1e-300)
        v_outer = (self.k * one_minus ** (-g)).clamp_max(self.cap)
        value = torch.where(z <= 1 / (1 + g), z, torch.where(outer, v_outer, torch.full_like(z, self.cap)))
        dz_outer = g * self.k * one_minus ** (-g - 1)
        dz = torch.where(z <= 1 / (1 + g), torch.ones_like(z), torch.where(outer, dz_outer, torch.zeros_like(z)))
        return value, (dz * torch.sign(x)).unsqueeze(-1)

    def value(self, states: Tensor, t: float) -> Tensor:
        return self._parts(states)[0]

    def gradients(self, states: Tensor, t: float) -> tuple[Tensor, Tensor]:
        _, gx = self._parts(states)
        return gx, torch.zeros_like(gx[:, 0])

    def evaluate(self, states: Tensor, t: float) -> tuple[Tensor, Tensor, Tensor]:
        value, gx = self._parts(states)
        return value, gx, torch.zeros_like(gx[:, 0])
