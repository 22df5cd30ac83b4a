"""The proof of ``ras.mode=sound``: robust mode's values turned into a sublevel-set certificate, swept
backwards over held steps (:func:`prove`).

Held steps of ``delta`` seconds (:func:`proof_step`) start at ``s_k = k delta``; step ``k`` is led by the value
of its window (``chain_i`` on ``[t_{r,i-1}, t_{r,i}]``, ``finish`` on the finish window). The certificate is a level
``L_k(c)`` per step and cell: the proven set at ``s_k`` is ``C_k = {x : V_k(x) <= L_k(c(x))}`` (``V_k`` the
leading value's interpolant at ``s_k``, ``c(x)`` the cell :meth:`~.cells.CellGrid.cell_of` gives ``x``). A cell
passes at ``L`` with a candidate control (:func:`~neural_ras.certification.proof.bounds.candidate_controls`)
when every state of the cell, under every disturbance signal, stays in the cell's sweep (inside the grid,
clear of the forever obstacle and of every obstacle whose window the step meets) and, if ``V_k(x) <= L``,
ends in ``C_{k+1}``: for every cell ``c'`` the end can lie in, ``M_c'(lambda) + lambda L <= L_{k+1}(c')`` for a
multiplier ``lambda`` (:meth:`StepBounds.landing_thresholds`: the states of the cell below ``L`` that end in
``c'`` end below its level), or (finish window) the cell lies in ``I_M`` (:mod:`.invariance`), whose table
takes over. ``L_k(c)`` is the greatest level the cell passes at with some control (every smaller level
passes too); a cell whose level lies below its least corner holds no state of ``C_k`` and keeps the
greatest such level (:func:`.bounds.empty_at_least`: the same set, the most room for the cells that end there). A
level per cell lets a cell where the values rise along every control hold down only the cells whose states
can reach it, not the whole set. Only the cells within a held step of a cell that meets ``C_{k+1}`` get a bound: the
states of any other cell can only end where ``C_{k+1}`` is empty.

Hand-overs are implications between node values, cell by cell: at ``t_{r,i}``, ``chain_i``'s end ``<= L``
implies the next value's start ``<= L + max_corners(next - end)`` and, for a convex target, ``r_i <= L +
max_corners(r_i - end)`` (``r_i`` lies below its interpolant); at the end of the finish window ``finish <=
L`` implies ``V_gamma <= L + max_corners(V_gamma - finish)``, so ``C_K`` lies in ``I_M``.

The controller proven is the table: at ``s_k``, the state's cell's control, held for ``delta``; from the
first step start in the finish window or after at which the state is in ``I_M``, ``I_M``'s table for ever,
each control held for ``delta / im_substeps`` (:func:`im_substeps`: ``I_M``'s cells may be finer).
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, field

import torch
from torch import Tensor

from neural_ras.certification.proof.bounds import StepBounds, candidate_controls, empty_at_least, grid_speed
from neural_ras.certification.proof.cells import CellGrid, is_convex, overlapped, refined_nodes
from neural_ras.certification.proof.held_values import held_values
from neural_ras.certification.proof.invariance import NOT_PROVEN, ImProof, prove_im
from neural_ras.certification.proof.settings import ProofSettings
from neural_ras.certification.proof.step import step_levels
from neural_ras.grid.value_function import GridValueFunction
from neural_ras.problem import Problem


@dataclass(frozen=True)
class Proof:
    """A finished proof (module docstring).

    Attributes:
        delta: the held step, seconds.
        controls: ``(U, m)`` candidate controls.
        step_values: each step's leading value name, ``K`` entries.
        step_times: ``(K,)`` each step's leading value time at its start.
        start_nodes: ``V_0``'s node values on the proof's grid (the leading value at ``s = 0``; NaN without a
            proof); ``start_levels``: ``(*cells)`` ``L_0``, each cell's level (``-inf``: nothing proven there).
        members: ``(K,)`` how many cells meet ``C_k`` (their level at least their least corner).
        deadline_members: ``(q,)`` how many meet ``chain_i``'s set at its deadline; ``end_members``: the finish
            value's at the end of its window.
        tables: ``(K, *cells)`` uint8 controls (:data:`NOT_PROVEN` outside ``C_k``).
        im: ``I_M``'s proof.
        margin: the float margin of every comparison.
        settings: what it ran with.
        seconds: the proof's wall time.
    """

    delta: float
    controls: Tensor
    step_values: tuple[str, ...]
    step_times: Tensor
    start_nodes: Tensor
    start_levels: Tensor
    members: Tensor
    deadline_members: Tensor
    end_members: int
    tables: Tensor
    im: ImProof
    margin: float
    settings: ProofSettings
    seconds: float


def cell_speed(problem: Problem, controls: Tensor) -> float:
    """The most grid cells per second any state moves along any dim under ``controls`` (:func:`grid_speed`)."""
    return float((grid_speed(problem, controls) / torch.tensor(problem.grid.spacings, dtype=torch.float64)).max())


def step_base(problem: Problem, settings: ProofSettings) -> float:
    """The span every held step divides: with ``certificate=grid`` the values' smaller frame spacing (the sweep
    reads their frames), with ``held`` the greatest multiple of it that divides every deadline, the finish
    horizon and every avoid time (the held-step programme makes its own frames); a ValueError where a deadline,
    window or frame spacing is no multiple of the smaller frame spacing."""
    base = min(problem.frame_dt, problem.finish_frame_step)
    spans = [*problem.reach_times, problem.finish_horizon, problem.frame_dt, problem.finish_frame_step,
             *problem.avoid_times]
    off = [s for s in spans if abs(s / base - round(s / base)) > 1e-9]
    if off:
        raise ValueError(f"ras.mode=sound needs every deadline, window and frame spacing to be a multiple of "
                         f"{base} s (the smaller frame spacing); {off} are not")
    if settings.certificate == "grid":
        return base
    return base * math.gcd(*(round(s / base) for s in [*problem.reach_times, problem.finish_horizon,
                                                        *problem.avoid_times]))


def proof_step(problem: Problem, controls: Tensor, settings: ProofSettings) -> float:
    """The held step: :func:`step_base` over the least ``k`` with which no candidate control moves any state more
    than ``settings.held_cells`` of the problem grid's cells along any dim (the velocity enclosure over the whole
    grid)."""
    base = step_base(problem, settings)
    speed = cell_speed(problem, controls) / settings.held_cells
    return base / max(1, math.ceil(base * speed * (1 + 1e-9)))


def im_substeps(problem: Problem, controls: Tensor, delta: float, settings: ProofSettings) -> int:
    """How many of ``I_M``'s held steps make one of the sweep's: the least count with which one moves a state at
    most ``held_cells / im_refine`` grid cells (``I_M``'s cells are ``im_refine`` times finer)."""
    return max(1, math.ceil(delta * cell_speed(problem, controls) * settings.im_refine / settings.held_cells - 1e-9))


@dataclass
class _Sweep:
    problem: Problem
    values: Mapping[str, GridValueFunction]
    bounds: StepBounds
    safe: Tensor
    clear: list[Tensor]
    im: ImProof
    im_whole: Tensor
    im_levels: Tensor
    im_nodes: Tensor
    margin: float
    factor: int
    multipliers: Tensor
    recent: dict[tuple[int, float], Tensor] = field(default_factory=dict)

    def nodes(self, value: GridValueFunction, t: float) -> Tensor:
        """``value``'s node values at value time ``t`` on the proof's grid (the last two asked are kept: the
        backward sweep's step ends where the next one it takes starts)."""
        key = (id(value), t)
        if key not in self.recent:
            self.recent = {**dict(list(self.recent.items())[-1:]),
                           key: refined_nodes(self.problem.grid, value.frame(t), self.factor)}
        return self.recent[key]

    def step(self, value: GridValueFunction, t: float, t_end: float, s: float, next_levels: Tensor, finish: bool
             ) -> tuple[Tensor, Tensor]:
        """Step from value time ``t`` (forward time ``s``) to ``t_end`` (``t + delta``, the next step's start), with
        ``L_{k+1}`` ``next_levels`` ``(C,)``: ``(L_k (C,), table (*cells))`` (:func:`.step.step_levels`; in the
        finish window a cell that lies whole in ``I_M`` is handed to ``I_M``'s table)."""
        start, end = self.nodes(value, t), self.nodes(value, t_end)
        safe = self.safe
        for j, clear in enumerate(self.clear):
            if s < self.problem.avoid_times[j + 1] and s + self.bounds.delta > self.problem.avoid_times[j]:
                safe = safe & clear
        levels, choice = step_levels(self.problem, self.bounds, start, end, safe, next_levels, self.margin,
                                     self.multipliers, self.im_whole if finish else None)
        meets = levels >= self.bounds.cells.corner_min(start).reshape(-1)
        table = torch.where(meets, choice.to(torch.uint8), torch.full_like(choice, NOT_PROVEN, dtype=torch.uint8))
        return levels, table.reshape(self.bounds.cells.shape)

    def handover(self, end: Tensor, after: Tensor, after_levels: Tensor, target) -> Tensor:
        """``(C,)`` the levels of a value whose end nodes ``end`` hand over to nodes ``after`` proven at
        ``after_levels`` ``(C,)`` (and, with a target set, must lie in it), cell by cell."""
        cells = self.bounds.cells
        levels = after_levels - self.margin - cells.corner_max(after - end).reshape(-1)
        if target is not None:
            states = cells.grid.states(dtype=torch.float64)
            levels = torch.minimum(levels, -self.margin - cells.corner_max(target.target_function(states) - end
                                                                          ).reshape(-1))
        return levels


def _forever_safe(problem: Problem, bounds: StepBounds) -> Tensor:
    """``(C, U)`` bool: the cells and controls whose sweep is inside the grid (:attr:`StepBounds.valid`) and
    clear of the forever obstacle."""
    if problem.forever_obstacle is None:
        return bounds.valid
    return bounds.valid & bounds.clear(problem.forever_obstacle)


def _bounds(problem: Problem, factor: int, controls: Tensor, delta: float, settings: ProofSettings) -> StepBounds:
    return StepBounds.build(problem, CellGrid(problem.grid.refined(factor)), delta, controls, settings.split,
                            settings.enclosure_steps)


def _setup(problem: Problem, values: Mapping[str, GridValueFunction], settings: ProofSettings) -> _Sweep:
    controls = candidate_controls(problem.dynamics, settings.control_levels)
    concave = [i + 1 for i, target in enumerate(problem.targets) if not is_convex(target)]
    if concave:
        raise ValueError(f"ras.mode=sound proves targets whose function is convex (balls, boxes, their "
                         f"intersections); target(s) {concave} of {problem.name} are not")
    largest = max(float(v.values.abs().max()) for v in values.values())
    values_error = max(v.storage_error for v in values.values())
    margin = settings.float_margin * (1 + largest) + 4 * values_error
    l_star = values["finish"].meta.get("im_level")
    if l_star is None:
        raise ValueError("the finish value carries no I_M level (meta['im_level']); solve it again")
    rclvf = values["rclvf"].frame(0.0)
    delta = proof_step(problem, controls, settings)
    im_bounds = _bounds(problem, settings.im_refine, controls, delta / im_substeps(problem, controls, delta, settings),
                        settings)
    im_nodes = refined_nodes(problem.grid, rclvf, settings.im_refine)
    im = prove_im(problem, im_bounds, im_nodes, _forever_safe(problem, im_bounds), float(l_star), margin,
                  settings.multiplier_values(), settings.im_rounds)
    if settings.certificate == "held" and im.level is not None:
        values, held_largest = held_values(problem, controls, delta, rclvf,
                                           im.node_levels(im_bounds.cells, problem.grid))
        margin = max(margin, settings.float_margin * (1 + held_largest) + 4 * values_error)
    bounds = _bounds(problem, settings.refine, controls, delta, settings)
    clear = [bounds.clear(obstacle) for obstacle in problem.obstacles]
    # I_M's levels on the sweep's cells: a cell lies whole in I_M when every I_M cell it overlaps does, and
    # hands over at the least level of those
    meets = im.meets()
    whole = meets & (im_bounds.cells.corner_max(im_nodes) <= im.levels - margin)
    inside = torch.where(meets, im.levels, torch.full_like(im.levels, -math.inf))
    im_whole = overlapped(whole, im_bounds.cells, bounds.cells, torch.all).reshape(-1)
    im_levels = overlapped(inside, im_bounds.cells, bounds.cells, torch.amin).reshape(-1)
    return _Sweep(problem, values, bounds, _forever_safe(problem, bounds), clear, im, im_whole, im_levels,
                  refined_nodes(problem.grid, rclvf, settings.refine), margin, settings.refine,
                  settings.multiplier_values())


def prove(problem: Problem, values: Mapping[str, GridValueFunction], settings: ProofSettings) -> Proof:
    """Prove robust mode's values ``values`` (``chain_i``, ``finish``, ``rclvf``, grid values on the problem's
    grid) for every disturbance signal (module docstring); with ``settings.certificate = "held"`` the sublevel
    sets are of the proof's own held-step values (:mod:`.held_values`), robust mode's giving ``I_M``'s
    R-CLVF and level only."""
    began = time.perf_counter()
    sweep = _setup(problem, values, settings)
    delta, cells = sweep.bounds.delta, sweep.bounds.cells
    q = problem.num_targets
    total = round((problem.reach_times[-1] + problem.finish_horizon) / delta)
    tables = torch.full((total, *cells.shape), NOT_PROVEN, dtype=torch.uint8)
    times = torch.zeros(total, dtype=torch.float64)
    members = torch.zeros(total, dtype=torch.int64)
    deadline_members = torch.zeros(q, dtype=torch.int64)
    names: list[str] = [""] * total
    levels = torch.full((math.prod(cells.shape),), -math.inf, dtype=torch.float64)
    if sweep.im.level is None:
        nowhere = torch.full(cells.grid.shape, math.nan, dtype=torch.float64)
        return Proof(delta, sweep.bounds.controls, tuple(names), times, nowhere, levels.reshape(cells.shape), members,
                     deadline_members, 0, tables, sweep.im, sweep.margin, settings, time.perf_counter() - began)
    values = sweep.values
    finish = values["finish"]
    end = sweep.nodes(finish, 0.0)
    # whole in I_M at the window's end: I_M's table from then on
    levels = torch.where(sweep.im_whole, torch.inf, sweep.handover(end, sweep.im_nodes, sweep.im_levels, None))
    least = cells.corner_min(end).reshape(-1)
    end_members = int((levels >= least).sum())
    levels = empty_at_least(levels, least)
    for phase in range(q + 1, 0, -1):
        name = "finish" if phase == q + 1 else f"chain_{phase}"
        value = values[name]
        start, deadline = problem.value_window(name)
        first, last = round(start / delta), round(deadline / delta)
        for k in range(last - 1, first - 1, -1):
            t = k * delta - deadline
            t_end = min((k + 1) * delta - deadline, 0.0)
            levels, tables[k] = sweep.step(value, t, t_end, k * delta, levels, phase == q + 1)
            members[k] = int((tables[k] != NOT_PROVEN).sum())
            times[k], names[k] = t, name
        if phase > 1:
            before = sweep.nodes(values[f"chain_{phase - 1}"], 0.0)
            levels = sweep.handover(before, sweep.nodes(value, start - deadline), levels, problem.targets[phase - 2])
            least = cells.corner_min(before).reshape(-1)
            deadline_members[phase - 2] = int((levels >= least).sum())
            levels = empty_at_least(levels, least)
    start_nodes = sweep.nodes(values[names[0]], float(times[0]))
    return Proof(delta, sweep.bounds.controls, tuple(names), times, start_nodes, levels.reshape(cells.shape), members,
                 deadline_members, end_members, tables, sweep.im, sweep.margin, settings,
                 time.perf_counter() - began)
