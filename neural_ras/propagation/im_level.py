"""``I_M``, the largest sublevel set of the R-CLVF clear of the forever obstacle (and the domain
edge), computed from its definition: where Algorithm 1's stabilize block ends."""

from __future__ import annotations

import math

import torch

from neural_ras.problem import Problem
from neural_ras.value import ValueFunction, below_cap

IM_REFINE = 2
"""The default refinement per dim of the grid ``I_M``'s level is computed on (Algorithm 1's, the certified
run's grid check, robust mode's finish target)."""


class EmptyIMError(ValueError):
    """The R-CLVF has no ``I_M`` (its SRCIS meets the forever obstacle or the domain edge, or no value
    lies below its divergence cap), so no state can finish the stabilize phase with it."""


def compute_im_level(
    problem: Problem, rclvf: ValueFunction, refine: int = IM_REFINE, dtype: torch.dtype = torch.float64
) -> float:
    """The level ``l*`` of ``I_M = {V_gamma < l*}``, from its definition.

    ``l*`` is the smallest R-CLVF value over the nodes (of ``problem.grid`` refined ``refine``
    times per dim) that lie in the forever obstacle (``c >= 0``) or on the grid's non-periodic
    boundary, so ``{V_gamma < l*}`` meets neither the obstacle nor the domain edge (nodes outside
    ``D_gamma`` bind no level below the cap). With no binding node it is the largest finite node
    value below the divergence cap; a value within rounding of the cap (interpolated between capped
    nodes) counts as capped (:func:`~neural_ras.value.below_cap`).

    Raises:
        EmptyIMError: when ``l* <= 0``, i.e. the SRCIS ``{V_gamma <= 0}`` itself meets the obstacle or
            the domain edge. A sublevel set below 0 is not invariant under the stabilize ACS (inside
            the SRCIS ``dV/dt < -hat_gamma V`` lets ``V`` rise towards 0), so no ``I_M`` exists and
            Algorithm 1 could certify nothing; a too large offset ``a`` (e.g. one inflated by a
            coarse grid) is the usual cause.
    """
    grid = problem.grid
    fine = grid.refined(refine)
    nodes = fine.states(dtype).reshape(-1, grid.ndim)
    cap = float(rclvf.meta.get("divergence_cap", float("inf")))
    binding_min = math.inf
    finite_max = -math.inf
    for chunk in torch.split(nodes, 1 << 18):
        values = rclvf.value(chunk, 0.0)
        finite = below_cap(values, cap)
        if finite.any():
            finite_max = max(finite_max, float(values[finite].max()))
        binding = torch.zeros(chunk.shape[0], dtype=torch.bool)
        if problem.forever_obstacle is not None:
            binding |= problem.forever_obstacle.obstacle_function(chunk) >= 0
        for d in range(grid.ndim):
            if not grid.is_periodic(d):
                binding |= (chunk[:, d] <= grid.lo[d]) | (chunk[:, d] >= grid.hi[d])
        hit = binding & finite
        if hit.any():
            binding_min = min(binding_min, float(values[hit].min()))
    if math.isfinite(binding_min):
        if binding_min <= 0:
            raise EmptyIMError(
                f"I_M is empty: the R-CLVF's SRCIS {{V <= 0}} meets the forever obstacle or the domain edge "
                f"(smallest value there {binding_min:.4g} <= 0, offset a = {rclvf.meta.get('a')}); lower the "
                "R-CLVF offset a or refine the grid"
            )
        return binding_min
    if not math.isfinite(finite_max):
        raise EmptyIMError("the R-CLVF has no finite value below its divergence cap on the grid: I_M is empty")
    return finite_max
