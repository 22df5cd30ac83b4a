"""Lax-Friedrichs numerical Hamiltonian on a grid, built once from the shared dynamics.

The value PDE in time-to-go ``tau = -t`` is ``V_tau = H(x, grad V)`` with
``H(x, p) = min_u max_d p . (f + G_u u + G_d d)`` (controller minimises, disturbance maximises).
With one-sided derivatives ``p^-``, ``p^+`` the Lax-Friedrichs approximation of its right-hand side is

    ``H(x, (p^+ + p^-)/2) + sum_i alpha_i (p^+_i - p^-_i) / 2``.

This is ``-Hhat`` for the standard LF flux ``Hhat(x, p^-, p^+) = G(x, pbar) - sum_i alpha_i (p^+_i - p^-_i)/2``
of the forward equation ``V_tau + G = 0`` with ``G = -H``: in time-to-go the dissipation term is a
positive diffusion, which is what keeps the backward integration monotone (hj_reachability's backward
solve does the same through its ``time_direction`` sign).

``alpha_i >= max |dH/dp_i|`` comes from ``dynamics.max_speed``: *global* takes its maximum over the
grid (one constant per dimension), *local* keeps it per node. The dynamics are time-invariant, so
``f``, ``G_u``, ``G_d`` are evaluated on the grid once; entries that are identically zero are dropped
and constant ones become Python floats, which keeps the fused (compiled) stage lean.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor

from neural_ras.domain import Grid
from neural_ras.dynamics import ControlAffineDynamics

Coefficient = Tensor | float | None
"""A node field reduced to None (identically 0), a float (constant) or a ``(*shape)`` tensor."""

DISSIPATIONS = ("global", "local")


def _reduce(field: Tensor) -> Coefficient:
    """Simplify a ``(*shape)`` node field to None / float / tensor."""
    first = field.reshape(-1)[0]
    if bool((field == first).all()):
        value = float(first)
        return None if value == 0.0 else value
    return field.contiguous()


def _mul(a: Tensor, b: Coefficient) -> Tensor | None:
    """``a * b`` with None meaning zero."""
    if b is None:
        return None
    return a if isinstance(b, float) and b == 1.0 else a * b


def _sum(terms: Sequence[Tensor | None]) -> Tensor | None:
    kept = [t for t in terms if t is not None]
    if not kept:
        return None
    total = kept[0]
    for t in kept[1:]:
        total = total + t
    return total


class GridHamiltonian:
    """``H(x, p)`` and the LF right-hand side at every node of a grid.

    Args:
        dynamics: the shared control-affine dynamics.
        grid: the grid (its dimension must match ``dynamics.state_dim``).
        dissipation: ``"global"`` or ``"local"``.
        dtype, device: where the node fields live.
    """

    def __init__(
        self,
        dynamics: ControlAffineDynamics,
        grid: Grid,
        dissipation: str = "global",
        dtype: torch.dtype = torch.float64,
        device: torch.device | str = "cpu",
    ) -> None:
        if dissipation not in DISSIPATIONS:
            raise ValueError(f"unknown dissipation {dissipation!r}; expected one of {list(DISSIPATIONS)}")
        if grid.ndim != dynamics.state_dim:
            raise ValueError(f"grid has {grid.ndim} dimensions, the dynamics {dynamics.state_dim}")
        self.ndim = grid.ndim
        self.dissipation = dissipation
        states = grid.states(dtype=dtype, device=device)
        drift = dynamics.drift(states)
        g_u = dynamics.control_matrix(states)
        g_d = dynamics.disturbance_matrix(states)
        n = self.ndim
        self.drift: list[Coefficient] = [_reduce(drift[..., i]) for i in range(n)]
        self.control: list[list[Coefficient]] = [
            [_reduce(g_u[..., i, j]) for i in range(n)] for j in range(dynamics.control_dim)
        ]
        self.disturbance: list[list[Coefficient]] = [
            [_reduce(g_d[..., i, j]) for i in range(n)] for j in range(dynamics.disturbance_dim)
        ]
        self.control_box = list(zip(dynamics.control_lo, dynamics.control_hi))
        self.disturbance_box = list(zip(dynamics.disturbance_lo, dynamics.disturbance_hi))
        speed = dynamics.max_speed(states)
        self.max_alpha: tuple[float, ...] = tuple(float(speed[..., i].max()) for i in range(n))
        rates = speed / torch.tensor(grid.spacings, dtype=dtype, device=device)
        if dissipation == "global":
            self.alpha: list[Coefficient] = [a if a != 0.0 else None for a in self.max_alpha]
            self.max_rate = sum(a / dx for a, dx in zip(self.max_alpha, grid.spacings))
        else:
            self.alpha = [_reduce(speed[..., i]) for i in range(n)]
            self.max_rate = float(rates.sum(-1).max())

    def time_step(self, cfl: float) -> float:
        """CFL step ``dt = cfl / max_x sum_i(alpha_i(x) / dx_i)`` (inf when nothing moves).

        With global dissipation ``alpha_i`` is constant, so this is ``cfl / sum_i(max alpha_i / dx_i)``; with
        local dissipation the per-node sum is the (less restrictive, still monotone) bound hj_reachability uses.
        """
        return cfl / self.max_rate if self.max_rate > 0 else float("inf")

    def hamiltonian(self, grad: Sequence[Tensor]) -> Tensor:
        """``H(x, p)`` at every node: ``grad`` is ``n`` tensors ``(*shape)`` (``p_i``) -> ``(*shape)``."""
        terms: list[Tensor | None] = [_mul(p, f) for p, f in zip(grad, self.drift)]
        for column, (lo, hi) in zip(self.control, self.control_box):
            coeff = _sum([_mul(p, g) for p, g in zip(grad, column)])
            if coeff is not None:
                terms.append(-hi * coeff.abs() if lo == -hi else torch.minimum(coeff * lo, coeff * hi))
        for column, (lo, hi) in zip(self.disturbance, self.disturbance_box):
            coeff = _sum([_mul(p, g) for p, g in zip(grad, column)])
            if coeff is not None:
                terms.append(hi * coeff.abs() if lo == -hi else torch.maximum(coeff * lo, coeff * hi))
        total = _sum(terms)
        return total if total is not None else torch.zeros_like(grad[0])

    def lax_friedrichs(self, left: Sequence[Tensor], right: Sequence[Tensor]) -> Tensor:
        """The time-to-go right-hand side ``H(x, (p^+ + p^-)/2) + sum_i alpha_i (p^+_i - p^-_i)/2``."""
        mean = [0.5 * (a + b) for a, b in zip(left, right)]
        dissipation = _sum([_mul(0.5 * (b - a), alpha) for a, b, alpha in zip(left, right, self.alpha)])
        ham = self.hamiltonian(mean)
        return ham if dissipation is None else ham + dissipation
