"""Admissible control sets (ACS): half-spaces ``a . u <= b`` from any value function, their
intersection with the control box, emptiness, and sampling (the paper's section III).

Conventions (the paper's): ``V <= 0`` is good; the controller minimises ``V`` and the disturbance
maximises it. States ``(N, n)``, controls ``(N, m)``, disturbances ``(N, k)``; value time ``t <= 0``.

Half-spaces (one per value function, batched over states):

* reach / finite avoid / avoid forever (eqs. ReachACS, wtAvoidACS_finite, AvoidACS_infinite):
  ``a = dV/dx . G_u``, ``b = -dV/dt - dV/dx . (f + G_d d*)`` with ``d*`` the worst case of *that*
  value (``argmax_d dV/dx . G_d d``), so the half-space holds against every disturbance. The paper
  imposes it only "on the zero level set"; numerically that is a band around 0, see
  :class:`ACSSettings`.
* stabilize (eq. SCS_CLVF2): ``a . u < -hat_gamma V - dV/dx . (f + G_d d*)`` (strict), imposed
  everywhere in ``D_gamma``; outside ``D_gamma`` (``V >= divergence_cap`` or undefined) the set is
  empty. The strict inequality is represented as ``a . u <= b - strict_margin``.

The intersection of any number of half-spaces with the box is represented by its vertices: for a
scalar control these are the two ends of the exact interval; for a vector control every
intersection point of ``m`` tight constraints (half-spaces or box faces) is computed and kept only
if it verifiably satisfies every constraint. A bounded non-empty polytope has a vertex, so this
search is complete; sets thinner than ``vertex_tol`` count as empty (conservative, still sound).
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields
from typing import Any

import torch
from torch import Tensor

from neural_ras.dynamics import ControlAffineDynamics
from neural_ras.dynamics.base import apply_transpose
from neural_ras.value import ValueFunction

SAMPLING_POLICIES: tuple[str, ...] = ("uniform", "center", "value_optimal")
BANDED_KINDS: tuple[str, ...] = ("reach", "avoid", "avoid_forever", "reach_avoid")
HALFSPACE_FORMS: tuple[str, ...] = ("level", "paper")


@dataclass(frozen=True)
class ACSSettings:
    """How the ACS is built.

    The band: with ``w(x) = delta * (|dV/dx| . alpha(x) + |dV/dt|)``, where ``alpha`` is the
    dynamics' per-dimension speed bound (:meth:`ControlAffineDynamics.max_speed`), ``w`` bounds how
    much ``V`` can change along any trajectory in one sample-and-hold step of length ``delta``.
    A banded value imposes

    * no constraint where ``V < -band_lower * w`` (the state cannot reach the zero level within the
      next step, whatever the control: the paper's ``V < 0`` case);
    * the half-space where ``-band_lower * w <= V <= band_upper * w`` (the paper's ``V = 0`` case);
    * an empty set where ``V > band_upper * w`` (the paper's ``V > 0`` case); ``band_upper > 0``
      absorbs the ``O(delta^2)`` creep of a held control and interpolation error at the boundary.

    With ``band_lower >= 1`` a state entering the band from below has ``V <= 0`` at the end of
    that step. The band never affects soundness: Algorithm 1 checks the real target and obstacle
    functions along every trajectory.

    The half-space inside the band (``halfspace``):

    * ``paper``: ``a . u <= b``, i.e. ``dV/ds <= 0`` (eq. Value_constraint) everywhere in the band.
      Where the HJ equation holds with equality (the interior of a reach tube outside the target)
      ``b = min_u a . u``, so this set is the single optimal control and numerical error makes it
      empty about half of the time.
    * ``level`` (default): ``a . u <= b - (V + level_margin) / delta``, i.e. the first-order
      prediction ``V + delta dV/ds`` of the value at the end of the held step is
      ``<= -level_margin``: the paper's condition "the trajectory enters the zero sublevel set of
      ``V(., t + delta)``" per step. It equals ``paper`` on the zero level set (up to the margin),
      leaves slack ``-V / delta`` inside, and is satisfied by every control once ``V <= -w``
      (continuous with the unconstrained region below the band). States ride the boundary of a
      reach tube (the paper's Remark 1); the tiny ``level_margin`` keeps them on the inner side, so
      the real check ``r_i <= 0`` at the deadline is not decided by rounding.

    Sampling: on a reach tube's boundary the ACS is (numerically) the single optimal control, and
    a random control that uses all of the slack leaves the next step at the mercy of grid error.
    ``uniform`` and ``center`` therefore draw from the ACS with every banded ``b`` lowered by
    ``sample_margin * w / delta`` (the step aims ``sample_margin * w`` deeper) where that set is
    non-empty, and take the ACS control that decreases the primary value fastest elsewhere.
    Emptiness -- and so the RAS set's membership test -- always uses the untightened ACS.

    Closed half-spaces get ``closed_tol`` of slack (``a . u <= b + closed_tol``): on a reach tube's
    boundary ``b = min_u a . u`` exactly and rounding alone would otherwise empty the set.

    Attributes:
        band_lower: ``>= 0``, lower edge of the band in units of ``w``.
        band_upper: ``>= 0``, upper edge of the band in units of ``w``.
        halfspace: ``level`` or ``paper``, the constraint inside the band (see above).
        level_margin: ``>= 0``, ``level`` form: the step aims at ``V <= -level_margin``.
        sample_margin: ``>= 0``, tightening of the set uniform / center sampling draws from, in units of ``w``.
        closed_tol: ``>= 0``, slack of closed (non-stabilize) half-spaces.
        strict_margin: ``>= 0``, the strict stabilize inequality ``a.u < b`` is ``a.u <= b - margin``.
        vertex_tol: ``> 0``, vector controls: vertices are computed with every constraint tightened
            by this amount and then checked against the untightened ones.
    """

    band_lower: float = 1.0
    band_upper: float = 0.1
    halfspace: str = "level"
    level_margin: float = 1e-6
    sample_margin: float = 0.5
    closed_tol: float = 1e-9
    strict_margin: float = 1e-9
    vertex_tol: float = 1e-10

    def __post_init__(self) -> None:
        if self.halfspace not in HALFSPACE_FORMS:
            raise ValueError(f"ACSSettings.halfspace must be one of {HALFSPACE_FORMS}, got {self.halfspace!r}")
        for name in ("band_lower", "band_upper", "level_margin", "sample_margin", "closed_tol", "strict_margin"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"ACSSettings.{name} must be >= 0, got {getattr(self, name)}")
        if not self.vertex_tol > 0:
            raise ValueError(f"ACSSettings.vertex_tol must be > 0, got {self.vertex_tol}")

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any]) -> ACSSettings:
        """Build from a mapping with some of the field names (unknown keys are an error)."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(cfg) - known)
        if unknown:
            raise ValueError(f"unknown ACS settings {unknown}; expected some of {sorted(known)}")
        return cls(**{k: v if k == "halfspace" else float(v) for k, v in cfg.items()})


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

    Adds the columns one by one: on CPU, torch's reduction over a last dimension of 2-3 entries
    costs about 20x the column adds at Algorithm 1's batch sizes (a profile of DI problem 2 found
    these sums among its hot spots).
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
    t: float,
    delta: float,
    settings: ACSSettings,
    terms: DynamicsTerms | None = None,
) -> HalfSpace:
    """The banded reach / avoid / avoid-forever half-space of one value at value time ``t``.

    Args:
        name: label for reports.
        dynamics: the system.
        value_function: any :class:`ValueFunction` of a banded kind (:data:`BANDED_KINDS`).
        states: ``(N, n)``.
        t: value time (``-horizon <= t <= 0``; ignored by stationary values).
        delta: the sample-and-hold step, sets the band (see :class:`ACSSettings`).
        settings: band and tolerances.
        terms: the dynamics at ``states`` if already evaluated (:func:`dynamics_terms`).
    """
    if value_function.kind not in BANDED_KINDS:
        raise ValueError(f"value {name!r} has kind {value_function.kind!r}; a banded ACS needs one of {BANDED_KINDS}")
    values, grad_x, grad_t = value_function.evaluate(states, t)
    terms = terms or dynamics_terms(dynamics, states)
    a, drift_term, d_star = _coefficients(terms, grad_x)
    b = -grad_t - drift_term
    width = step_change_bound(terms, grad_x, grad_t, delta)
    if settings.halfspace == "level":
        b = b - (values + settings.level_margin) / delta
    b = b + settings.closed_tol
    finite = torch.isfinite(values) & torch.isfinite(b) & torch.isfinite(a).all(-1)
    empty = ~finite | (values > settings.band_upper * width)
    active = finite & (values >= -settings.band_lower * width - settings.level_margin) & ~empty
    return HalfSpace(name, a, b, active, empty, values, d_star, settings.sample_margin * width / delta)


def stabilize_halfspace(
    name: str,
    dynamics: ControlAffineDynamics,
    value_function: ValueFunction,
    states: Tensor,
    hat_gamma: float,
    settings: ACSSettings,
    terms: DynamicsTerms | None = None,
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
    values, grad_x, _ = value_function.evaluate(states, 0.0)
    a, drift_term, d_star = _coefficients(terms or dynamics_terms(dynamics, states), grad_x)
    b = -hat_gamma * values - drift_term - settings.strict_margin
    finite = torch.isfinite(values) & torch.isfinite(b) & torch.isfinite(a).all(-1)
    empty = ~finite | (values >= cap)
    return HalfSpace(name, a, b, ~empty, empty, values, d_star, torch.zeros_like(b))


@dataclass
class AdmissibleSet:
    """The intersection of half-spaces with the control box, as its vertices.

    Attributes:
        vertices: ``(N, V, m)``; for a scalar control ``V = 2`` (the interval's ends).
        valid: ``(N, V)`` bool, which vertices exist.
        empty: ``(N,)`` bool, no admissible control (``~valid.any(-1)``).
    """

    vertices: Tensor
    valid: Tensor
    empty: Tensor


def intersect(
    halfspaces: Sequence[HalfSpace], lo: Tensor, hi: Tensor, settings: ACSSettings | None = None
) -> AdmissibleSet:
    """Intersect half-spaces (only where ``active``) with the box ``[lo, hi]`` (``(m,)`` each)."""
    settings = settings or ACSSettings()
    if not halfspaces:
        raise ValueError("intersect needs at least one half-space")
    m = lo.shape[-1]
    n_states = halfspaces[0].b.shape[0]
    forced_empty = torch.zeros(n_states, dtype=torch.bool, device=lo.device)
    for hs in halfspaces:
        if hs.a.shape != (n_states, m) or hs.b.shape != (n_states,):
            raise ValueError(
                f"half-space {hs.name!r} has a {tuple(hs.a.shape)}, b {tuple(hs.b.shape)}; "
                f"expected ({n_states}, {m}) and ({n_states},)"
            )
        forced_empty = forced_empty | hs.empty
    aset = _interval(halfspaces, lo, hi) if m == 1 else _vertex_search(halfspaces, lo, hi, settings)
    aset.valid = aset.valid & ~forced_empty.unsqueeze(-1)
    aset.empty = ~aset.valid.any(-1)
    return aset


def _interval(halfspaces: Sequence[HalfSpace], lo: Tensor, hi: Tensor) -> AdmissibleSet:
    """Exact interval ``[L, U]`` for a scalar control."""
    n_states = halfspaces[0].b.shape[0]
    lower = lo.expand(n_states).clone()
    upper = hi.expand(n_states).clone()
    infeasible = torch.zeros(n_states, dtype=torch.bool, device=lo.device)
    for hs in halfspaces:
        a, b = hs.a[:, 0], hs.b
        safe_a = torch.where(a == 0, torch.ones_like(a), a)
        bound = b / safe_a
        lower = torch.where(hs.active & (a < 0), torch.maximum(lower, bound), lower)
        upper = torch.where(hs.active & (a > 0), torch.minimum(upper, bound), upper)
        infeasible = infeasible | (hs.active & (a == 0) & (b < 0))
    valid = (~infeasible & (lower <= upper)).unsqueeze(-1).expand(n_states, 2)
    return AdmissibleSet(torch.stack([lower, upper], -1).unsqueeze(-1), valid.clone(), ~valid[:, 0])


def _vertex_search(halfspaces: Sequence[HalfSpace], lo: Tensor, hi: Tensor, settings: ACSSettings) -> AdmissibleSet:
    """All vertices of ``{u in box : a_i . u <= b_i}`` by solving every ``m`` x ``m`` tight system."""
    m = lo.shape[-1]
    n_states = halfspaces[0].b.shape[0]
    eye = torch.eye(m, dtype=lo.dtype, device=lo.device)
    rows = [torch.where(hs.active.unsqueeze(-1), hs.a, torch.zeros_like(hs.a)) for hs in halfspaces]
    rhs = [torch.where(hs.active, hs.b, torch.ones_like(hs.b)) for hs in halfspaces]
    a_hs = torch.stack(rows, 1)
    b_hs = torch.stack(rhs, 1)
    half_width = 0.5 * (hi - lo)
    tol = torch.minimum(torch.full_like(lo, settings.vertex_tol), half_width)
    a_all = torch.cat([a_hs, eye.expand(n_states, m, m), -eye.expand(n_states, m, m)], 1)
    b_tight = torch.cat(
        [b_hs - settings.vertex_tol, (hi - tol).expand(n_states, m), (-(lo + tol)).expand(n_states, m)], 1
    )
    combos = torch.tensor(list(itertools.combinations(range(a_all.shape[1]), m)), device=lo.device)
    a_sys = a_all[:, combos]
    b_sys = b_tight[:, combos]
    solution, info = torch.linalg.solve_ex(a_sys, b_sys.unsqueeze(-1))
    vertices = solution.squeeze(-1)
    conditioned = torch.linalg.det(a_sys).abs() > 1e-12 * a_sys.abs().amax((-1, -2)).clamp_min(1e-300) ** m
    in_box = ((vertices >= lo) & (vertices <= hi)).all(-1)
    satisfied = ((a_hs.unsqueeze(1) * vertices.unsqueeze(2)).sum(-1) <= b_hs.unsqueeze(1)).all(-1)
    valid = (info == 0) & conditioned & torch.isfinite(vertices).all(-1) & in_box & satisfied
    vertices = torch.where(valid.unsqueeze(-1), vertices, torch.zeros_like(vertices))
    return AdmissibleSet(vertices, valid, ~valid.any(-1))


def sample(aset: AdmissibleSet, policy: str, uniforms: Tensor, direction: Tensor | None = None) -> Tensor:
    """Pick one control per state from the ACS: ``(N, m)`` (zeros where the set is empty).

    Policies:
        ``uniform``: the paper's random control. Scalar: uniform on ``[L, U]``. Vector: a random
            convex combination of the vertices (Dirichlet(1, ..., 1) weights); it covers the whole
            set but is not uniform in it.
        ``center``: the mean of the vertices (the interval's midpoint for a scalar control).
        ``value_optimal``: ``argmin_{u in ACS} direction . u`` -- with ``direction = a`` of the
            primary value (reach in the reach-avoid block, the R-CLVF in the stabilize block) this
            is the HJ optimal control of that value restricted to the ACS; for a scalar control it
            is the value-optimal control clipped to ``[L, U]`` (the midpoint where ``a = 0``).

    Args:
        aset: the admissible set.
        policy: one of :data:`SAMPLING_POLICIES`.
        uniforms: ``(N, V)`` independent uniform(0, 1) numbers (used by ``uniform``).
        direction: ``(N, m)``, required by ``value_optimal``.
    """
    if policy not in SAMPLING_POLICIES:
        raise ValueError(f"unknown sampling policy {policy!r}; expected one of {SAMPLING_POLICIES}")
    if policy == "value_optimal" and direction is None:
        raise ValueError("sampling policy 'value_optimal' needs the primary value's direction a")
    if aset.vertices.shape[-1] == 1:
        return _sample_interval(aset, policy, uniforms, direction)
    valid = aset.valid
    weights_dtype = aset.vertices.dtype
    if policy == "uniform":
        weights = -torch.log(uniforms.clamp_min(1e-300))
    elif policy == "center":
        weights = torch.ones_like(valid, dtype=weights_dtype)
    else:
        score = (aset.vertices * direction.unsqueeze(1)).sum(-1)
        score = torch.where(valid, score, torch.full_like(score, float("inf")))
        best = score.min(-1, keepdim=True).values
        weights = (valid & (score <= best + _TIE * best.abs().clamp_min(1.0))).to(weights_dtype)
    weights = torch.where(valid, weights, torch.zeros_like(weights))
    total = weights.sum(-1, keepdim=True)
    weights = weights / torch.where(total > 0, total, torch.ones_like(total))
    return (weights.unsqueeze(-1) * aset.vertices).sum(1)


_TIE = 1e-12  # relative tolerance under which two vertices' scores tie for ``value_optimal``


def _sample_interval(aset: AdmissibleSet, policy: str, uniforms: Tensor, direction: Tensor | None) -> Tensor:
    """:func:`sample` for a scalar control, whose ACS is the interval ``[L, U]`` of its two vertices:
    the same controls as the vertex weighting, without its reductions. ``(N, 1)``."""
    lower, upper = aset.vertices[:, 0, 0], aset.vertices[:, 1, 0]
    midpoint = 0.5 * lower + 0.5 * upper
    if policy == "uniform":
        u = lower + uniforms[:, 0] * (upper - lower)
    elif policy == "center":
        u = midpoint
    else:
        score_lower, score_upper = lower * direction[:, 0], upper * direction[:, 0]
        best = torch.minimum(score_lower, score_upper)
        tolerance = _TIE * best.abs().clamp_min(1.0)
        lower_ties, upper_ties = score_lower <= best + tolerance, score_upper <= best + tolerance
        u = torch.where(lower_ties & upper_ties, midpoint, torch.where(lower_ties, lower, upper))
    return torch.where(aset.empty, torch.zeros_like(u), u).unsqueeze(-1)


def contains(halfspaces: Sequence[HalfSpace], controls: Tensor, lo: Tensor, hi: Tensor) -> Tensor:
    """Whether ``controls`` ``(N, m)`` satisfy every active half-space and the box: ``(N,)`` bool."""
    ok = ((controls >= lo) & (controls <= hi)).all(-1)
    for hs in halfspaces:
        ok = ok & ~hs.empty & (~hs.active | ((hs.a * controls).sum(-1) <= hs.b))
    return ok
