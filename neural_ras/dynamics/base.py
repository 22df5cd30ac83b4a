"""Control- and disturbance-affine dynamics, written once in torch for every part of neural_ras.

The system is ``x' = f(x) + G_u(x) u + G_d(x) d`` with ``u`` in the box ``[control_lo, control_hi]``
and ``d`` in the box ``[disturbance_lo, disturbance_hi]``.

Conventions (the paper's): the controller *minimises* the value and the disturbance *maximises*
it, for reach, avoid and R-CLVF values alike, so the Hamiltonian is always
``H(x, p) = min_u max_d p . (f(x) + G_u(x) u + G_d(x) d)``.

Shapes: states ``(..., n)``, controls ``(..., m)``, disturbances ``(..., k)``; ``G_u`` is
``(..., n, m)`` and ``G_d`` is ``(..., n, k)``. Every method is batched over the leading dims and
works for float32 and float64 on any device.
"""

from __future__ import annotations

import abc
import copy
from collections.abc import Sequence

import torch
from torch import Tensor

from neural_ras.validation import check_number, check_numbers


def _as_bound(values: Sequence[float] | float, size: int, name: str) -> tuple[float, ...]:
    """Return ``values`` as a tuple of ``size`` floats (a scalar is broadcast)."""
    if isinstance(values, (int, float)):
        values = [values] * size
    out = tuple(float(v) for v in check_numbers(name, values))
    if len(out) != size:
        raise ValueError(f"{name} has {len(out)} entries {list(out)}, expected {size}")
    return out


def apply_matrix(matrix: Tensor, inputs: Tensor) -> Tensor:
    """``G v`` for ``G`` ``(..., n, c)`` and ``v`` ``(..., c)`` (or ``(c,)``) -> ``(..., n)``, as a sum of
    ``c`` scaled columns: with the 1-3 inputs of control-affine systems this is several times faster
    on CPU than a batched matmul of tiny matrices (Algorithm 1 evaluates the dynamics at every RK4
    stage)."""
    out = matrix[..., 0] * inputs[..., 0:1]
    for j in range(1, matrix.shape[-1]):
        out = out + matrix[..., j] * inputs[..., j : j + 1]
    return out


def apply_transpose(matrix: Tensor, row: Tensor) -> Tensor:
    """``p . G`` (``G^T p``) for ``G`` ``(..., n, c)`` and ``p`` ``(..., n)`` -> ``(..., c)``, as a sum of
    ``n`` scaled rows (the coefficients of ``u`` and ``d`` in ``dV/dt``; see :func:`apply_matrix`)."""
    out = row[..., 0:1] * matrix[..., 0, :]
    for i in range(1, matrix.shape[-2]):
        out = out + row[..., i : i + 1] * matrix[..., i, :]
    return out


class ControlAffineDynamics(abc.ABC):
    """Base class: subclasses set the dimensions and boxes and implement the three matrices.

    Args:
        state_dim: ``n``.
        control_lo, control_hi: the control box, ``m`` entries each (``lo <= hi``).
        disturbance_lo, disturbance_hi: the disturbance box, ``k`` entries each; use ``k = 0``
            (empty sequences) for a system without disturbance.
        periodic_dims: indices of angular state dimensions (period given by the grid).
    """

    def __init__(
        self,
        state_dim: int,
        control_lo: Sequence[float],
        control_hi: Sequence[float],
        disturbance_lo: Sequence[float] = (),
        disturbance_hi: Sequence[float] = (),
        periodic_dims: Sequence[int] = (),
    ) -> None:
        check_number("state_dim", state_dim, minimum=1, integer=True)
        self.state_dim = int(state_dim)
        self.control_lo = _as_bound(control_lo, len(control_lo), "control_lo")
        self.control_hi = _as_bound(control_hi, len(self.control_lo), "control_hi")
        self.disturbance_lo = _as_bound(disturbance_lo, len(disturbance_lo), "disturbance_lo")
        self.disturbance_hi = _as_bound(disturbance_hi, len(self.disturbance_lo), "disturbance_hi")
        for name, lo, hi in (
            ("control", self.control_lo, self.control_hi),
            ("disturbance", self.disturbance_lo, self.disturbance_hi),
        ):
            if any(a > b for a, b in zip(lo, hi)):
                raise ValueError(f"{name} box has lo {list(lo)} above hi {list(hi)}")
        if len(self.control_lo) < 1:
            raise ValueError("a system needs at least one control input")
        bad = [d for d in periodic_dims if not 0 <= d < state_dim]
        if bad:
            raise ValueError(f"periodic_dims {bad} outside the state dimensions 0..{state_dim - 1}")
        self.periodic_dims = tuple(sorted(int(d) for d in periodic_dims))

    @property
    def control_dim(self) -> int:
        """``m``, the number of control inputs."""
        return len(self.control_lo)

    @property
    def disturbance_dim(self) -> int:
        """``k``, the number of disturbance inputs (0 without disturbance)."""
        return len(self.disturbance_lo)

    @abc.abstractmethod
    def drift(self, states: Tensor) -> Tensor:
        """``f(x)``: ``(..., n)`` -> ``(..., n)``."""

    @abc.abstractmethod
    def control_matrix(self, states: Tensor) -> Tensor:
        """``G_u(x)``: ``(..., n)`` -> ``(..., n, m)``."""

    def disturbance_matrix(self, states: Tensor) -> Tensor:
        """``G_d(x)``: ``(..., n)`` -> ``(..., n, k)``; zero columns by default."""
        return states.new_zeros(*states.shape, self.disturbance_dim)

    constant_input_matrices: bool = False
    """Whether ``G_u`` and ``G_d`` are the same at every state (what a proof's enclosure needs,
    :mod:`neural_ras.dynamics.enclosure`)."""

    def drift_enclosure(self, lo: Tensor, hi: Tensor) -> tuple[Tensor, Tensor]:
        """``(flo, fhi)`` ``(..., n)`` with ``flo <= f(x) <= fhi`` for every ``x`` in the box ``[lo, hi]``
        ``(..., n)`` (rigorous up to float64 rounding; what ``ras.mode=sound`` proves with). A system
        without one cannot be proven."""
        raise NotImplementedError(f"{type(self).__name__} has no drift enclosure, so ras.mode=sound cannot prove "
                                  "its sets (implement drift_enclosure(lo, hi))")

    def box(self, kind: str, like: Tensor) -> tuple[Tensor, Tensor]:
        """The ``control`` or ``disturbance`` box as tensors ``(m,)``/``(k,)`` on ``like``'s device."""
        lo, hi = {
            "control": (self.control_lo, self.control_hi),
            "disturbance": (self.disturbance_lo, self.disturbance_hi),
        }[kind]
        return (
            torch.tensor(lo, dtype=like.dtype, device=like.device),
            torch.tensor(hi, dtype=like.dtype, device=like.device),
        )

    def dynamics(self, states: Tensor, controls: Tensor, disturbances: Tensor | None = None) -> Tensor:
        """``x' = f + G_u u + G_d d``: states ``(..., n)``, controls ``(..., m)``,
        disturbances ``(..., k)`` or None for zero -> ``(..., n)``.

        Algorithm 1 calls this at every RK4 stage of every held step; a system may override it with
        its closed form (no matrices built) as long as it equals this generic one."""
        dx = self.drift(states) + apply_matrix(self.control_matrix(states), controls)
        if disturbances is not None and self.disturbance_dim > 0:
            dx = dx + apply_matrix(self.disturbance_matrix(states), disturbances)
        return dx

    def rk4_step(self, states: Tensor, controls: Tensor, disturbances: Tensor | None, dt: float) -> Tensor:
        """One classical RK4 step of :meth:`dynamics` over ``dt`` seconds with ``controls`` and ``disturbances``
        held (shapes as there): ``(..., n)``, periodic coordinates not wrapped."""
        k1 = self.dynamics(states, controls, disturbances)
        k2 = self.dynamics(states + 0.5 * dt * k1, controls, disturbances)
        k3 = self.dynamics(states + 0.5 * dt * k2, controls, disturbances)
        k4 = self.dynamics(states + dt * k3, controls, disturbances)
        return states + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)

    def control_coefficients(self, states: Tensor, grad_values: Tensor) -> Tensor:
        """``grad V . G_u(x)``, the linear coefficient of ``u`` in ``dV/dt``: ``(..., m)``."""
        return apply_transpose(self.control_matrix(states), grad_values)

    def disturbance_coefficients(self, states: Tensor, grad_values: Tensor) -> Tensor:
        """``grad V . G_d(x)``: ``(..., k)``."""
        return apply_transpose(self.disturbance_matrix(states), grad_values)

    def optimal_control(self, states: Tensor, grad_values: Tensor) -> Tensor:
        """``argmin_u grad V . G_u u`` over the box (bang-bang; the box centre where the
        coefficient is exactly 0): ``(..., m)``."""
        lo, hi = self.box("control", states)
        coeff = self.control_coefficients(states, grad_values)
        return torch.where(coeff > 0, lo, torch.where(coeff < 0, hi, 0.5 * (lo + hi)))

    def optimal_disturbance(self, states: Tensor, grad_values: Tensor) -> Tensor:
        """``argmax_d grad V . G_d d`` over the box, the worst case for the controller:
        ``(..., k)`` (the box centre where the coefficient is exactly 0)."""
        lo, hi = self.box("disturbance", states)
        coeff = self.disturbance_coefficients(states, grad_values)
        return torch.where(coeff > 0, hi, torch.where(coeff < 0, lo, 0.5 * (lo + hi)))

    def hamiltonian(self, states: Tensor, grad_values: Tensor) -> Tensor:
        """``H(x, p) = min_u max_d p . (f + G_u u + G_d d)``: ``(..., n)`` x2 -> ``(...)``.

        Closed form over boxes: ``p.f + sum_j min(c_j lo_j, c_j hi_j) + sum_l max(e_l lo_l, e_l hi_l)``
        with ``c = p.G_u`` and ``e = p.G_d``.
        """
        lo, hi = self.box("control", states)
        coeff = self.control_coefficients(states, grad_values)
        ham = (grad_values * self.drift(states)).sum(-1)
        ham = ham + torch.minimum(coeff * lo, coeff * hi).sum(-1)
        if self.disturbance_dim > 0:
            dlo, dhi = self.box("disturbance", states)
            dcoeff = self.disturbance_coefficients(states, grad_values)
            ham = ham + torch.maximum(dcoeff * dlo, dcoeff * dhi).sum(-1)
        return ham

    def max_speed(self, states: Tensor) -> Tensor:
        """Per-dimension bound ``alpha_i(x) >= max_{u,d} |f_i + (G_u u)_i + (G_d d)_i|``: ``(..., n)``.

        Since ``H`` is linear in ``(f + G_u u + G_d d)``, this also bounds ``|dH/dp_i|``, which is
        what Lax-Friedrichs dissipation needs (global LF takes the max over the grid).
        """
        lo, hi = self.box("control", states)
        u_mag = torch.maximum(lo.abs(), hi.abs())
        speed = self.drift(states).abs() + apply_matrix(self.control_matrix(states).abs(), u_mag)
        if self.disturbance_dim > 0:
            dlo, dhi = self.box("disturbance", states)
            d_mag = torch.maximum(dlo.abs(), dhi.abs())
            speed = speed + apply_matrix(self.disturbance_matrix(states).abs(), d_mag)
        return speed

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(n={self.state_dim}, u in {list(zip(self.control_lo, self.control_hi))}, "
            f"d in {list(zip(self.disturbance_lo, self.disturbance_hi))}, periodic={list(self.periodic_dims)})"
        )


DEFAULT_CONTROL_RESERVE = 0.1
"""The share of the control box robust mode's chained and finish values leave to the ACS (grid and networks)
on a problem with a disturbance input (:func:`resolved_control_reserve`)."""


def resolved_control_reserve(dynamics: ControlAffineDynamics, reserve: float | None) -> float:
    """``reserve``, or when None :data:`DEFAULT_CONTROL_RESERVE` with a disturbance input and 0 without one.

    The reserve buys slack against other disturbance signals and the values' numerical error. Without a
    disturbance the one trajectory Algorithm 1 simulates is the closed loop a user runs, so the run's own
    checks certify it and a reserve only shrinks the set (BENCHMARKS.md, "Robust mode")."""
    if reserve is not None:
        return float(reserve)
    return DEFAULT_CONTROL_RESERVE if dynamics.disturbance_dim > 0 else 0.0


def with_control_reserve(dynamics: ControlAffineDynamics, reserve: float) -> ControlAffineDynamics:
    """A copy of ``dynamics`` whose control box is shrunk about its centre to ``1 - reserve`` of its width
    (``0 <= reserve < 1``); everything else is shared. A value solved for the copy leaves the real
    controller ``reserve`` of its authority to spare."""
    if not 0 <= reserve < 1:
        raise ValueError(f"control reserve must be in [0, 1), got {reserve!r}")
    if reserve == 0:
        return dynamics
    reduced = copy.copy(dynamics)
    centre = [0.5 * (a + b) for a, b in zip(dynamics.control_lo, dynamics.control_hi)]
    half = [0.5 * (1 - reserve) * (b - a) for a, b in zip(dynamics.control_lo, dynamics.control_hi)]
    reduced.control_lo = tuple(c - h for c, h in zip(centre, half))
    reduced.control_hi = tuple(c + h for c, h in zip(centre, half))
    return reduced
