"""The intersection of half-spaces with the control box, represented by its vertices.

For a scalar control these are the two ends of the exact interval; for a vector control every
intersection point of ``m`` tight constraints (half-spaces or box faces) is computed and kept only
if it verifiably satisfies every constraint. A bounded non-empty polytope has a vertex, so this
search is complete; sets thinner than ``vertex_tol`` count as empty (conservative, still sound).
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass

import torch
from torch import Tensor

from neural_ras.acs.halfspaces import HalfSpace
from neural_ras.acs.settings import ACSSettings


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


def contains(halfspaces: Sequence[HalfSpace], controls: Tensor, lo: Tensor, hi: Tensor) -> Tensor:
    """Whether ``controls`` ``(N, m)`` satisfy every active half-space and the box: ``(N,)`` bool."""
    ok = ((controls >= lo) & (controls <= hi)).all(-1)
    for hs in halfspaces:
        ok = ok & ~hs.empty & (~hs.active | ((hs.a * controls).sum(-1) <= hs.b))
    return ok
