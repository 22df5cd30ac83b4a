"""The half-spaces ``a . u <= b`` of the reach, avoid and stabilize admissible control sets, batched
over states (the paper's eqs. ReachACS, wtAvoidACS_finite, AvoidACS_infinite and SCS_CLVF2).

Conventions: ``V <= 0`` is good; the controller minimises ``V`` and the disturbance maximises it.
States ``(N, n)``, controls ``(N, m)``, disturbances ``(N, k)``; value time ``t <= 0``. Each
half-space uses the worst disturbance ``d*`` of *its own* value, so it holds against every disturbance.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch
from torch import Tensor

from neural_ras.acs.held_step import StepVariation
from neural_ras.acs.settings import BANDED_KINDS, ACSSettings
from neural_ras.domain import StencilCache
from neural_ras.dynamics import ControlAffineDynamics
from neural_ras.dynamics.base import apply_transpose
from neural_ras.value import ValueFunction, below_cap, evaluate_at, storage_error


@dataclass
class HalfSpace:
    """One value function's constraint ``a . u <= b`` at a batch of states.

    Attributes:
        name: label of the value function (for reports).
        a: ``(N, m)``.
        b: ``(N,)`` (strict constraints already include the margin).
        active: ``(N,)`` bool, whether the half-space constrains the state (else all of U).
        empty: ``(N,)`` bool, the value forces an empty set (``V`` above the band, outside
            ``D_gamma``, or undefined).
        values: ``(N,)`` the value ``V`` at the states.
        worst_disturbance: ``(N, k)`` the worst case ``d*`` of this value.
        tightening: ``(N,)`` how much :func:`tightened` lowers ``b`` for sampling (see
            :attr:`ACSSettings.sample_margin`).
    """

    name: str
    a: Tensor
    b: Tensor
    active: Tensor
    empty: Tensor
    values: Tensor
    worst_disturbance: Tensor
    tightening: Tensor

    def select(self, keep: Tensor) -> HalfSpace:
        """The half-space at the rows ``keep`` (a mask or indices)."""
        return HalfSpace(
            self.name,
            self.a[keep],
            self.b[keep],
            self.active[keep],
            self.empty[keep],
            self.values[keep],
            self.worst_disturbance[keep],
            self.tightening[keep],
        )


def tightened(halfspaces: Sequence[HalfSpace]) -> list[HalfSpace]:
    """The half-spaces with ``b - tightening``: the set uniform / center sampling draws from."""
    return [
        HalfSpace(h.name, h.a, h.b - h.tightening, h.active, h.empty, h.values, h.worst_disturbance, h.tightening)
        for h in halfspaces
    ]


@dataclass
class DynamicsTerms:
    """The dynamics at a batch of states, computed once per step and shared by every half-space.

    Attributes:
        drift: ``f(x)`` ``(N, n)``; control_matrix: ``G_u`` ``(N, n, m)``; disturbance_matrix:
        ``G_d`` ``(N, n, k)``; speed: the per-dimension speed bound ``alpha(x)`` ``(N, n)``;
        d_lo, d_hi: the disturbance box ``(k,)``.
    """

    drift: Tensor
    control_matrix: Tensor
    disturbance_matrix: Tensor
    speed: Tensor
    d_lo: Tensor
    d_hi: Tensor


def dynamics_terms(dynamics: ControlAffineDynamics, states: Tensor) -> DynamicsTerms:
    """Evaluate ``f``, ``G_u``, ``G_d`` and ``alpha`` at ``states`` ``(N, n)``."""
    d_lo, d_hi = dynamics.box("disturbance", states)
    return DynamicsTerms(
        dynamics.drift(states),
        dynamics.control_matrix(states),
        dynamics.disturbance_matrix(states),
        dynamics.max_speed(states),
        d_lo,
        d_hi,
    )


def row_dot(x: Tensor, y: Tensor) -> Tensor:
    """``sum_j x[:, j] y[:, j]`` for ``(N, c)`` tensors with a short last dim (``y`` may be ``(c,)``), as ``(N,)``.

    Adds the columns one by one: on CPU, torch's reduction over a last dimension of 2-3 entries costs
    many times the column adds at Algorithm 1's batch sizes (BENCHMARKS.md, History, "Algorithm 1").
    """
    prod = x * y
    total = prod[:, 0]
    for j in range(1, prod.shape[-1]):
        total = total + prod[:, j]
    return total


def step_change_bound(terms: DynamicsTerms, grad_x: Tensor, grad_t: Tensor, delta: float) -> Tensor:
    """``w = delta * (|dV/dx| . alpha(x) + |dV/dt|)``: a bound on ``|V|``'s change in one step, ``(N,)``."""
    return delta * (row_dot(grad_x.abs(), terms.speed) + grad_t.abs())


def _coefficients(terms: DynamicsTerms, grad_x: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """``(a, grad V . (f + G_d d*), d*)`` for one value's gradient; ``d*`` maximises ``grad V . G_d d``
    (the box centre where the coefficient is 0)."""
    a = apply_transpose(terms.control_matrix, grad_x)
    drift_term = row_dot(grad_x, terms.drift)
    if terms.disturbance_matrix.shape[-1] == 0:
        return a, drift_term, grad_x.new_zeros(grad_x.shape[0], 0)
    e = apply_transpose(terms.disturbance_matrix, grad_x)
    d_star = torch.where(e > 0, terms.d_hi, torch.where(e < 0, terms.d_lo, 0.5 * (terms.d_lo + terms.d_hi)))
    return a, drift_term + row_dot(e, d_star), d_star


def value_halfspace(
    name: str,
    dynamics: ControlAffineDynamics,
    value_function: ValueFunction,
    states: Tensor,
    *,
    t: float,
    delta: float,
    settings: ACSSettings,
    terms: DynamicsTerms | None = None,
    step_variation: StepVariation | None = None,
    stencils: StencilCache | None = None,
) -> HalfSpace:
    """The banded reach / avoid / avoid-forever / reach-avoid half-space of one value at value time ``t``.

    Args:
        name: label for reports.
        dynamics: the system.
        value_function: any :class:`ValueFunction` of a banded kind (:data:`BANDED_KINDS`).
        states: ``(N, n)``.
        t: value time (``-horizon <= t <= 0``; ignored by stationary values).
        delta: the sample-and-hold step, sets the band (see :class:`ACSSettings`).
        settings: band and tolerances.
        terms: the dynamics at ``states`` if already evaluated (:func:`dynamics_terms`).
        step_variation: the held-step bounds at ``states`` (:class:`~neural_ras.acs.held_step.HeldStepBound`):
            ``b`` is lowered by ``kappa``, so the level form's ``V(end) <= -level_margin`` holds under every
            disturbance signal, and the half-space is inactive only below ``-band_lower * max(w, w_sup) -
            kappa delta`` (a state entering it has the slack its margin needs).

    A value kept rounded (:func:`~neural_ras.value.storage_error` ``e > 0``, float32 storage) aims at
    ``V <= -(level_margin + e)`` instead, so that the value it was solved as is at most ``-level_margin``.
        stencils: the caller's stencil cache for the states (:func:`~neural_ras.value.evaluate_at`).
    """
    if value_function.kind not in BANDED_KINDS:
        raise ValueError(f"value {name!r} has kind {value_function.kind!r}; a banded ACS needs one of {BANDED_KINDS}")
    values, grad_x, grad_t = evaluate_at(value_function, states, t, stencils)
    terms = terms or dynamics_terms(dynamics, states)
    a, drift_term, d_star = _coefficients(terms, grad_x)
    b = -grad_t - drift_term
    width = step_change_bound(terms, grad_x, grad_t, delta)
    margin = settings.level_margin + storage_error(value_function)
    if settings.halfspace == "level":
        b = b - (values + margin) / delta
    b = b + settings.closed_tol
    lower = settings.band_lower * width
    if step_variation is not None:
        kappa = step_variation.kappa(grad_x)
        b = b - kappa
        lower = settings.band_lower * torch.maximum(width, step_variation.w_sup) + kappa * delta
    finite = torch.isfinite(values) & torch.isfinite(b) & torch.isfinite(a).all(-1)
    empty = ~finite | (values > settings.band_upper * width)
    active = finite & (values >= -lower - margin) & ~empty
    return HalfSpace(name, a, b, active, empty, values, d_star, settings.sample_margin * width / delta)


def stabilize_halfspace(
    name: str,
    dynamics: ControlAffineDynamics,
    value_function: ValueFunction,
    states: Tensor,
    *,
    hat_gamma: float,
    settings: ACSSettings,
    terms: DynamicsTerms | None = None,
    stencils: StencilCache | None = None,
) -> HalfSpace:
    """The stabilize ACS (eq. SCS_CLVF2) of an R-CLVF: ``a . u < -hat_gamma V - dV/dx . (f + G_d d*)``.

    Active wherever ``V`` is finite and below ``meta['divergence_cap']`` (inside ``D_gamma``),
    empty elsewhere. The strict inequality becomes ``a . u <= b - settings.strict_margin``.
    """
    if value_function.kind != "rclvf":
        raise ValueError(f"value {name!r} has kind {value_function.kind!r}; the stabilize ACS needs 'rclvf'")
    if not hat_gamma >= 0:
        raise ValueError(f"hat_gamma must be >= 0, got {hat_gamma}")
    cap = float(value_function.meta.get("divergence_cap", float("inf")))
    values, grad_x, _ = evaluate_at(value_function, states, 0.0, stencils)
    a, drift_term, d_star = _coefficients(terms or dynamics_terms(dynamics, states), grad_x)
    b = -hat_gamma * values - drift_term - settings.strict_margin
    finite = torch.isfinite(values) & torch.isfinite(b) & torch.isfinite(a).all(-1)
    empty = ~finite | ~below_cap(values, cap)
    return HalfSpace(name, a, b, ~empty, empty, values, d_star, torch.zeros_like(b))
