"""One held step's levels: the greatest level each cell passes at, given the levels of the cells its states can
end in (:func:`step_levels`), for the backward sweep and for ``I_M``'s fixed point alike.
"""

from __future__ import annotations

import torch
from torch import Tensor

from neural_ras.certification.proof.bounds import StepBounds, empty_at_least
from neural_ras.certification.proof.cells import corner_bits
from neural_ras.certification.proof.held_values import held_flow
from neural_ras.problem import Problem


def hopeful(problem: Problem, bounds: StepBounds, start: Tensor, end: Tensor, flat: Tensor, next_levels: Tensor
            ) -> Tensor:
    """``(S, U)`` bool: the controls with which the least vertex of each cell ``flat`` ``(S,)`` (a state of the set
    at every level at which the cell meets it; ``start``, ``end``: the step's node values), moved one held step
    without disturbance (RK4), ends inside the grid at most at the level ``next_levels`` ``(C,)`` of the cell it
    ends in. Without that the cell's threshold with the control lies below its least corner, so the control need
    not be bounded there (leaving a control out can only lower a level: RK4's error changes what is bounded,
    never what is proven)."""
    cells = bounds.cells
    corners = cells.corner_values(start)[flat]
    index = torch.stack(torch.unravel_index(flat, cells.shape), -1) + corner_bits(cells.ndim)[corners.argmin(-1)]
    x = torch.tensor(cells.grid.lo, dtype=torch.float64) + index * torch.tensor(cells.spacings, dtype=torch.float64)
    count = bounds.controls.shape[0]
    calm = torch.zeros(problem.dynamics.disturbance_dim, dtype=torch.float64)
    y = held_flow(problem, x.repeat(count, 1), bounds.controls.repeat_interleave(flat.numel(), 0), calm,
                  bounds.delta)  # every cell under the first control, then the second, ...
    cell = cells.cell_of(y)
    ends_below = (cell >= 0) & (cells.grid.interpolate(end, y) <= next_levels[cell.clamp(min=0)])
    return ends_below.reshape(count, -1).T


def step_levels(problem: Problem, bounds: StepBounds, start: Tensor, end: Tensor, safe: Tensor, next_levels: Tensor,
                margin: float, multipliers: Tensor, handed: Tensor | None = None) -> tuple[Tensor, Tensor]:
    """``(levels (C,), choice (C,))``: each cell's level ``L`` (the greatest at which its states ``x`` with
    ``V(x) <= L``, ``V`` the interpolant of ``start``, end for every disturbance signal in a cell ``c'`` with
    ``V'(y) <= next_levels[c'] - margin``, ``V'`` of ``end``, under its control ``choice``, the step's sweep in
    ``safe`` ``(C, U)``) and that control; ``empty_at_least``'s level where it holds no state.

    A cell passes at every level (``inf``), with the control of steepest descent, when the nodes of every cell
    it can end in are below their levels, or when ``handed`` ``(C,)`` marks it (another table takes over);
    the cells within a held step of one that meets the next set get their threshold
    (:meth:`StepBounds.landing_thresholds`, over the controls :func:`hopeful` leaves, the control of steepest
    descent first), and a level at least the cell's greatest corner is raised to ``inf`` (the cell lies whole in
    its set either way); every other cell's states can only end where the next set is empty (``-inf``)."""
    cells = bounds.cells
    least = cells.corner_min(start).reshape(-1)
    below = (cells.corner_max(end).reshape(-1) <= next_levels - margin).reshape(cells.shape)
    inside = cells.window(below.to(torch.float64), torch.minimum, 0.0, bounds.radius).reshape(-1) > 0
    choice = bounds.descent(cells.gradient_ranges(end))
    inside &= safe[torch.arange(choice.numel()), choice]
    levels = torch.where(inside, torch.inf, -torch.inf).to(torch.float64)
    if handed is not None:
        levels = torch.where(handed, torch.inf, levels)
    meets_next = (next_levels >= cells.corner_min(end).reshape(-1)).reshape(cells.shape)
    near = cells.window(meets_next.to(torch.float64), torch.maximum, 0.0, bounds.radius).reshape(-1) > 0
    flat = (near & (levels < torch.inf) & safe.any(-1)).nonzero().squeeze(-1)
    if flat.numel():
        # the steepest descent first, the others where it leaves part of the cell out of its set
        allowed = safe[flat] & hopeful(problem, bounds, start, end, flat, next_levels)
        tau = bounds.landing_thresholds(start, end, flat, multipliers, next_levels, margin, allowed, choice[flat])
        levels[flat], choice[flat] = tau.max(-1)
        top = cells.corner_max(start).reshape(-1)[flat]
        levels[flat] = torch.where(levels[flat] >= top, torch.inf, levels[flat])  # whole in its set: all room
    return empty_at_least(levels, least), choice
