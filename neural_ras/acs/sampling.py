"""One control per state from an admissible control set, by a sampling policy."""

from __future__ import annotations

import torch
from torch import Tensor

from neural_ras.acs.intersection import AdmissibleSet

SAMPLING_POLICIES: tuple[str, ...] = ("uniform", "center", "value_optimal")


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
