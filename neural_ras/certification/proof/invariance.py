"""``I_M`` proven robustly invariant inside the R-CLVF's sublevel set ``{V <= l*}``: a level per cell, the
greatest fixed point of one held step (:func:`prove_im`).

``I_M = {x : V(x) <= L(c(x))}`` (``V`` the R-CLVF's multilinear interpolant, ``c(x)`` the cell of ``x``) is
robustly invariant under the held-step controller of the table when every cell that meets it (``L(c)`` at least
its least corner) has a control whose sweep is clear of the forever obstacle and inside the grid and with
which its states in ``I_M`` end in ``I_M`` for every disturbance signal: ``L <= T(L)``, with ``T`` one step of
:func:`~neural_ras.certification.proof.step.step_levels` from ``V`` to ``V`` (the sweep's bound with ``V' =
V``). The rounds ``L_{j+1} = min(L_j, T(L_j))`` fall, as ``T`` is monotone; a round that changes no level is a
fixed point, so ``I_M`` is proven. They start from the greatest single level ``l <= l*`` one step keeps
(:func:`single_level`), a fixed point at once; where there is none, from ``l*`` on the cells with a safe control,
and then they reach the greatest fixed point below ``l*`` (every invariant set of this kind inside ``{V <= l*}``
stays below every ``L_j``) when they settle. A level per cell lets a cell whose states near the shell can only be
kept by leaving some out hold down only the cells those states reach, not the whole set. ``I_M`` lies inside
``{V <= l*}``, clear of the forever obstacle.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from neural_ras.certification.proof.bounds import StepBounds, empty_at_least
from neural_ras.certification.proof.cells import CellGrid, reduce_along
from neural_ras.certification.proof.step import step_levels
from neural_ras.domain import Grid
from neural_ras.problem import Problem

NOT_PROVEN = 255
"""A table entry of a cell where the proof made no claim."""


@dataclass(frozen=True)
class ImProof:
    """``I_M``'s proof (module docstring).

    Attributes:
        levels: ``(*cells)`` float64 ``L(c)``, each cell's level (below its least corner where it holds no state).
        level: the greatest level of a cell that meets ``I_M`` (``I_M`` lies in ``{V <= level}``; None: ``I_M`` is
            empty or not proven).
        l_star: the level it started from.
        delta: its held step.
        rounds: the rounds of ``T`` taken.
        settled: whether the last round changed no level (else nothing is proven).
        table: ``(*cells)`` uint8: each cell's candidate control index (:data:`NOT_PROVEN` outside ``I_M``).
        failing: ``(*cells)`` bool: the cells that meet ``{V <= l*}`` and hold no state of ``I_M`` (where it fails).
    """

    levels: Tensor
    level: float | None
    l_star: float
    delta: float
    rounds: int
    settled: bool
    table: Tensor
    failing: Tensor

    def meets(self) -> Tensor:
        """``(*cells)`` bool: the cells that hold states of ``I_M`` (its table controls them)."""
        return self.table != NOT_PROVEN

    def node_levels(self, cells: CellGrid, grid: Grid) -> Tensor:
        """``(*grid.shape)``: at each node of ``grid`` (of which ``cells``, ``I_M``'s, are a refinement) the least
        level of the ``I_M`` cells around it (a guide for the held-step values, not part of the proof)."""
        out = self.levels
        for d in range(cells.ndim):
            factor = cells.shape[d] // (grid.shape[d] if grid.is_periodic(d) else grid.shape[d] - 1)
            index = torch.arange(grid.shape[d]) * factor
            around = torch.stack([index - 1, index], -1)
            around = around % cells.shape[d] if grid.is_periodic(d) else around.clamp(0, cells.shape[d] - 1)
            out = reduce_along(out, d, around, torch.amin)
        return out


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


def single_level(bounds: StepBounds, nodes: Tensor, safe: Tensor, l_star: float, margin: float, multipliers: Tensor
                 ) -> float:
    """The greatest level ``l <= l*`` whose sublevel set ``{V <= l}`` one held step keeps (every cell that meets
    it passes with ``M(lambda) <= (1 - lambda) l``, :meth:`StepBounds.landing_bound` with ``V' = V``, or its
    window's nodes are all ``<= l``): a cell passes at every level from a threshold up, an unsafe cell forbids
    every level from its least corner up (:func:`largest_level`)."""
    cells = bounds.cells
    least = cells.corner_min(nodes).reshape(-1)
    flat = (safe.any(-1) & (least <= l_star)).nonzero().squeeze(-1)
    threshold = torch.full((least.numel(),), torch.inf, dtype=torch.float64)
    if flat.numel():
        bound = bounds.landing_bound(nodes, nodes, flat, multipliers)
        bound = torch.where(safe[flat].unsqueeze(-1), bound, torch.full_like(bound, torch.inf))
        every = torch.where(bound + margin <= 0, -torch.inf, torch.inf)
        below_one = (bound + margin) / (1 - multipliers).clamp(min=1e-300)
        per_multiplier = torch.where(multipliers < 1, below_one, every).min(-1).values
        window = torch.where(safe[flat], bounds.window_max(nodes)[flat].unsqueeze(-1) + margin, torch.inf)
        threshold[flat] = torch.minimum(per_multiplier, window).min(-1).values
    unsafe = ~safe.any(-1)
    can_fail = ~unsafe & (threshold > least)
    return largest_level(l_star, least[unsafe], least[can_fail], threshold[can_fail])


def prove_im(problem: Problem, bounds: StepBounds, nodes: Tensor, safe: Tensor, l_star: float, margin: float,
             multipliers: Tensor, rounds: int) -> ImProof:
    """Prove ``I_M`` from the R-CLVF's node values ``nodes`` ``(*grid.shape)`` on the proof's grid; ``safe``
    ``(C, U)`` bool: the cells and controls whose sweep is inside the grid and clear of the forever obstacle;
    ``l_star`` the level to start from; ``margin`` the float margin of every comparison; ``multipliers`` the
    ``lambda`` of :meth:`StepBounds.landing_bound`; at most ``rounds`` rounds (module docstring)."""
    cells = bounds.cells
    least = cells.corner_min(nodes).reshape(-1)
    cap = torch.full_like(least, l_star)
    start = torch.full_like(cap, single_level(bounds, nodes, safe, l_star, margin, multipliers))
    if not bool((least <= start).any()):  # no single level is kept: the rounds start from l*
        start = cap
    levels = empty_at_least(torch.where(safe.any(-1), start, torch.full_like(cap, -math.inf)), least)
    choice = torch.zeros_like(least, dtype=torch.int64)
    taken, settled = 0, False
    while taken < rounds and not settled:
        after, choice = step_levels(problem, bounds, nodes, nodes, safe, levels, margin, multipliers)
        after = empty_at_least(torch.minimum(torch.minimum(after, cap), levels), least)
        taken, settled = taken + 1, bool(torch.equal(after, levels))
        levels = after
    meets = settled & (levels >= least)
    table = torch.where(meets, choice.to(torch.uint8), torch.full_like(choice, NOT_PROVEN, dtype=torch.uint8))
    level = float(levels[meets].max()) if bool(meets.any()) else None
    failing = ((least <= l_star) & ~meets).reshape(cells.shape)
    return ImProof(levels.reshape(cells.shape), level, l_star, bounds.delta, taken, settled,
                   table.reshape(cells.shape), failing)
