"""``I_M`` proven robustly invariant from the R-CLVF's node values, and the level it stabilizes to.

``I_M = {x : V(x) <= l}`` (``V`` the R-CLVF's multilinear interpolant) is invariant under the held-step
controller of the table when every cell that meets ``I_M`` (least corner ``<= l``) has a control whose sweep is
clear of the forever obstacle and inside the grid and with which every state of the cell in ``I_M`` ends in
it: ``M(lambda) <= (1 - lambda) l`` for a multiplier ``lambda`` (:meth:`StepBounds.landing_bound` with ``V' =
V``; ``lambda = 1``: ``V`` cannot rise over the step, whatever ``l``), or the window's nodes are all ``<= l``.
A cell and control pass at every level from a threshold up, so ``l`` is the greatest level up to ``l*`` that
no cell forbids (:func:`largest_level`: an unsafe cell forbids every level from its least corner up, a safe
cell the levels from its least corner to its threshold). Each cell's control is the one of least threshold
(of least rise, ``M(1)``, among those).

Stabilization: a cell that meets ``I_M`` *decreases* when its control's ``M(1) <= -delta hat_gamma max(least
corner, 0)``; ``stabilize_level`` is the greatest corner of the cells that meet ``I_M`` and do not decrease,
when that sublevel set is itself proven invariant (else ``l``): from anywhere in ``I_M`` each held step lowers
``V`` by at least ``delta hat_gamma`` times its cell's least value until ``V <= stabilize_level``, which then
holds.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from neural_ras.certification.proof.bounds import StepBounds

NOT_PROVEN = 255
"""A table entry of a cell where the proof made no claim."""


@dataclass(frozen=True)
class ImProof:
    """``I_M``'s proof (module docstring).

    Attributes:
        level: ``l``, the proven invariant level (None: no sublevel set that meets a cell is).
        l_star: the level it started from.
        delta: its held step.
        stabilize_level: the level every state of ``I_M`` is driven below and kept.
        table: ``(*cells)`` uint8: each cell's candidate control index (:data:`NOT_PROVEN` outside ``I_M``).
        failing: ``(*cells)`` bool: the cells that meet ``{V <= l*}`` and pass neither test (where it fails).
    """

    level: float | None
    l_star: float
    delta: float
    stabilize_level: float | None
    table: Tensor
    failing: Tensor


def _below(value: Tensor | float) -> float:
    return float(torch.nextafter(torch.as_tensor(value, dtype=torch.float64), torch.tensor(-torch.inf,
                                                                                        dtype=torch.float64)))


def largest_level(top: float, unsafe_least: Tensor, starts: Tensor, ends: Tensor) -> float:
    """The greatest level ``<= top`` below every unsafe cell's least corner ``unsafe_least`` and outside every
    forbidden interval ``[starts, ends)``."""
    level = min(top, _below(unsafe_least.min())) if unsafe_least.numel() else top
    while True:
        holding = (starts <= level) & (level < ends)
        if not bool(holding.any()):
            return level
        level = _below(starts[holding].min())


def prove_im(bounds: StepBounds, nodes: Tensor, safe: Tensor, l_star: float, margin: float, hat_gamma: float,
             multipliers: Tensor) -> ImProof:
    """Prove ``I_M`` from the R-CLVF's node values ``nodes`` ``(*grid.shape)`` on the proof's grid; ``safe``
    ``(C, U)`` bool: the cells and controls whose sweep is inside the grid and clear of the forever obstacle;
    ``l_star`` the level to start from; ``margin`` the float margin of every comparison; ``multipliers`` the
    ``lambda`` of :meth:`StepBounds.landing_bound` (module docstring)."""
    cells = bounds.cells
    least, greatest = cells.corner_min(nodes).reshape(-1), cells.corner_max(nodes).reshape(-1)
    window = bounds.window_max(nodes)
    flat = (safe.any(-1) & (least <= l_star)).nonzero().squeeze(-1)
    count = safe.shape[1]
    # threshold[c, u]: the cell passes with u at every level >= it (M + margin <= (1 - lambda) l); rise: lambda = 1
    threshold = torch.full((least.numel(), count), torch.inf, dtype=torch.float64)
    rise = torch.full_like(threshold, torch.inf)
    if flat.numel():
        bound = bounds.landing_bound(nodes, nodes, flat, multipliers)
        bound = torch.where(safe[flat].unsqueeze(-1), bound, torch.full_like(bound, torch.inf))
        every = torch.where(bound + margin <= 0, -torch.inf, torch.inf)
        below_one = (bound + margin) / (1 - multipliers).clamp(min=1e-300)
        per_multiplier = torch.where(multipliers < 1, below_one, every)
        window_pass = torch.where(safe[flat], window[flat].unsqueeze(-1) + margin, torch.inf)
        threshold[flat] = torch.minimum(per_multiplier.min(-1).values, window_pass)
        rise[flat] = bound[..., -1]
    cell_threshold = threshold.min(-1).values
    safe_cells = torch.isfinite(rise).any(-1)
    can_fail = safe_cells & (cell_threshold > least)

    def level_up_to(top: float) -> float:
        return largest_level(top, least[~safe_cells], least[can_fail], cell_threshold[can_fail])

    level = level_up_to(l_star)
    failing = ((least <= l_star) & (~safe_cells | (cell_threshold > l_star))).reshape(cells.shape)
    if not bool((least <= level).any()):
        return ImProof(None, l_star, bounds.delta, None, torch.full(cells.shape, NOT_PROVEN, dtype=torch.uint8),
                       failing)
    meets = least <= level
    # the control of least threshold passes at every level any control passes at (so at stabilize_level too);
    # among those, the one of least rise
    first = threshold == cell_threshold.unsqueeze(-1)
    best_rise, choice = torch.where(first, rise, torch.full_like(rise, torch.inf)).min(-1)
    decreasing = best_rise <= -margin - bounds.delta * hat_gamma * least.clamp(min=0)
    stuck = meets & ~decreasing
    stabilize = float(greatest[stuck].max()) if bool(stuck.any()) else float(least[meets].min())
    stabilize = level if level_up_to(stabilize) < stabilize else min(stabilize, level)
    table = torch.where(meets, choice.to(torch.uint8), torch.full_like(choice, NOT_PROVEN, dtype=torch.uint8))
    return ImProof(level, l_star, bounds.delta, stabilize, table.reshape(cells.shape), failing)
