"""``I_M`` proven robustly invariant from the R-CLVF's node values, and the level it stabilizes to.

``I_M = {x : V(x) <= l}`` (``V`` the R-CLVF's multilinear interpolant) is invariant under the held-step
controller that picks, on each cell, the candidate control of least rise ``beta`` (:meth:`StepBounds.rise`
with ``V' = V``) when every cell that meets ``I_M`` (least corner ``<= l``) has its window clear of the forever
obstacle and inside the grid, and either its window's nodes are all ``<= l`` (every step from it ends in
``I_M``) or ``beta <= 0`` (``V`` cannot rise over the step). ``l`` is the greatest such level up to ``l*``
(:func:`largest_level`: an unsafe cell forbids every level from its least corner up, a safe cell that can
rise the levels from its least corner to its window's greatest node).

Stabilization: a cell that meets ``I_M`` *decreases* when ``beta <= -delta hat_gamma max(least corner, 0)``;
``stabilize_level`` is the greatest corner of the cells that meet ``I_M`` and do not decrease, when that
sublevel set is itself proven invariant (else ``l``): from anywhere in ``I_M`` each held step lowers ``V`` by
at least ``delta hat_gamma`` times its cell's least value until ``V <= stabilize_level``, which then holds.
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


def prove_im(bounds: StepBounds, nodes: Tensor, safe: Tensor, l_star: float, margin: float, hat_gamma: float
             ) -> ImProof:
    """Prove ``I_M`` from the R-CLVF's node values ``nodes`` ``(*grid.shape)`` on the proof's grid; ``safe``
    ``(C, U)`` bool: the cells and controls whose sweep is inside the grid and clear of the forever obstacle;
    ``l_star``
    the level to start from; ``margin`` the float margin of every comparison."""
    cells = bounds.cells
    least, greatest = cells.corner_min(nodes).reshape(-1), cells.corner_max(nodes).reshape(-1)
    window = bounds.window_max(nodes)
    rise = torch.full_like(least, torch.inf)
    gradients = cells.gradient_ranges(nodes)
    choice = bounds.descent(gradients)
    flat = (safe.any(-1) & (least <= l_star)).nonzero().squeeze(-1)
    if flat.numel():
        beta = bounds.rise(nodes, nodes, gradients, flat)
        rise[flat], choice[flat] = torch.where(safe[flat], beta, torch.full_like(beta, torch.inf)).min(-1)
    safe = torch.isfinite(rise)
    can_rise = safe & (rise > -margin)

    def level_up_to(top: float) -> float:
        return largest_level(top, least[~safe], least[can_rise], window[can_rise] + margin)

    level = level_up_to(l_star)
    failing = ((least <= l_star) & (~safe | (can_rise & (window > l_star - margin)))).reshape(cells.shape)
    if not bool((least <= level).any()):
        return ImProof(None, l_star, bounds.delta, None, torch.full(cells.shape, NOT_PROVEN, dtype=torch.uint8),
                       failing)
    meets = least <= level
    decreasing = rise <= -margin - bounds.delta * hat_gamma * least.clamp(min=0)
    stuck = meets & ~decreasing
    stabilize = float(greatest[stuck].max()) if bool(stuck.any()) else float(least[meets].min())
    stabilize = level if level_up_to(stabilize) < stabilize else min(stabilize, level)
    table = torch.where(meets, choice.to(torch.uint8), torch.full_like(choice, NOT_PROVEN, dtype=torch.uint8))
    return ImProof(level, l_star, bounds.delta, stabilize, table.reshape(cells.shape), failing)
