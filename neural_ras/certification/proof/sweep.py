"""The proof of ``ras.mode=sound``: robust mode's values turned into a sublevel-set certificate, swept
backwards over held steps (:func:`prove`).

Held steps of ``delta`` seconds start at ``s_k = k delta``; step ``k`` is led by the value of its window
(``chain_i`` on ``[t_{r,i-1}, t_{r,i}]``, ``finish`` on the finish window). The certificate is a level
``L_k`` per step: the proven set at ``s_k`` is ``C_k = {x : V_k(x) <= L_k}`` (``V_k`` the leading value's
interpolant at ``s_k``). Step ``k`` is proven when every cell that meets ``C_k`` (least corner ``<= L_k``) has
a candidate control (:func:`~neural_ras.certification.proof.bounds.candidate_controls`) with which every
state of the cell, under every disturbance signal, stays in the cell's sweep (inside the grid, clear of
the forever obstacle and of every obstacle whose window the step meets) and ends in ``C_{k+1}``: the cell's
window's nodes of ``V_{k+1}`` are all ``<= L_{k+1}``, or ``M(lambda) + lambda L_k <= L_{k+1}`` for a multiplier
``lambda`` (:meth:`StepBounds.landing_bound`: the states of the cell below ``L_k`` end below ``L_{k+1}``),
or (finish window) the cell lies in ``I_M`` or the window's R-CLVF nodes are all ``<= l`` (:mod:`.invariance`).
Each cell gets a threshold ``tau`` (the greatest ``L_k`` it passes at) and ``L_k = min_c max(tau_c, least_c^-)``: the
greatest level whose every relevant cell passes (every smaller level passes too, so backwards from the
end the greedy level is the best of this form).

Hand-overs are implications between node values: at ``t_{r,i}``, ``chain_i``'s end ``<= L`` implies the
next value's start ``<= L + max_corners(next - end)`` and, for a convex target, ``r_i <= L +
max_corners(r_i - end)`` (``r_i`` lies below its interpolant); at the end of the finish window
``finish <= L`` implies ``V_gamma <= L + max_corners(V_gamma - finish)``, so ``C_K`` lies in ``I_M``.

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

from neural_ras.certification.proof.bounds import StepBounds, candidate_controls, grid_speed
from neural_ras.certification.proof.cells import CellGrid, is_convex, refined_nodes
from neural_ras.certification.proof.invariance import NOT_PROVEN, ImProof, prove_im
from neural_ras.certification.proof.settings import ProofSettings
from neural_ras.grid.value_function import GridValueFunction
from neural_ras.problem import Problem

UNSAFE, RISE = 0, 1
"""Why a step's level is what it is: its binding cell is unsafe (every control's sweep leaves the grid or meets
an obstacle), or its rise bound binds."""
BINDING_NAMES = ("unsafe", "rise")


@dataclass(frozen=True)
class Proof:
    """A finished proof (module docstring).

    Attributes:
        delta: the held step, seconds.
        controls: ``(U, m)`` candidate controls.
        step_values: each step's leading value name, ``K`` entries.
        step_times: ``(K,)`` each step's leading value time at its start.
        levels: ``(K,)`` ``L_k`` at each step start.
        deadline_levels: ``(q,)`` ``chain_i``'s level at its deadline.
        end_level: the finish value's level at the end of its window.
        tables: ``(K, *cells)`` uint8 controls (:data:`NOT_PROVEN` outside ``C_k``).
        im: ``I_M``'s proof.
        margin: the float margin of every comparison.
        binding: ``(K,)`` flat index of the cell that bounds each step's level (-1: none); ``binding_reason``
            ``(K,)``: :data:`BINDING_NAMES` index.
        relevant: ``(K,)`` cells that meet ``C_k``.
        settings: what it ran with.
        seconds: the proof's wall time.
    """

    delta: float
    controls: Tensor
    step_values: tuple[str, ...]
    step_times: Tensor
    levels: Tensor
    deadline_levels: Tensor
    end_level: float
    tables: Tensor
    im: ImProof
    margin: float
    binding: Tensor
    binding_reason: Tensor
    relevant: Tensor
    settings: ProofSettings
    seconds: float


def cell_speed(problem: Problem, controls: Tensor) -> float:
    """The most grid cells per second any state moves along any dim under ``controls`` (:func:`grid_speed`)."""
    return float((grid_speed(problem, controls) / torch.tensor(problem.grid.spacings, dtype=torch.float64)).max())


def proof_step(problem: Problem, controls: Tensor, held_cells: float) -> float:
    """The held step: the smaller frame spacing over the least ``k`` with which no candidate control moves any
    state more than ``held_cells`` of the problem grid's cells along any dim (the velocity enclosure over the
    whole grid), checked to divide every window."""
    speed = cell_speed(problem, controls) / held_cells
    base = min(problem.frame_dt, problem.finish_frame_step)
    spans = [*problem.reach_times, problem.finish_horizon, problem.frame_dt, problem.finish_frame_step,
             *problem.avoid_times]
    off = [s for s in spans if abs(s / base - round(s / base)) > 1e-9]
    if off:
        raise ValueError(f"ras.mode=sound needs every deadline, window and frame spacing to be a multiple of "
                         f"{base} s (the smaller frame spacing); {off} are not")
    return base / max(1, math.ceil(base * speed * (1 + 1e-9)))


def im_substeps(problem: Problem, controls: Tensor, delta: float, settings: ProofSettings) -> int:
    """How many of ``I_M``'s held steps make one of the sweep's: the least count with which one moves a state at
    most ``held_cells / im_refine`` grid cells (``I_M``'s cells are ``im_refine`` times finer)."""
    return max(1, math.ceil(delta * cell_speed(problem, controls) * settings.im_refine / settings.held_cells - 1e-9))


def _level(tau: Tensor, least: Tensor, ceiling: Tensor) -> tuple[float, int, int]:
    """``(L, binding cell, binding reason)``: ``L = min_c max(tau_c, least_c^-)`` (module docstring), capped at
    ``ceiling`` (a level above every node proves the whole grid)."""
    below = torch.nextafter(least, torch.full_like(least, -torch.inf))
    bound = torch.maximum(tau, below).reshape(-1)
    k = int(bound.argmin())
    level = min(float(bound[k]), float(ceiling))
    reason = UNSAFE if float(tau.reshape(-1)[k]) == -math.inf else RISE
    return level, (k if level < float(ceiling) else -1), reason


@dataclass
class _Sweep:
    problem: Problem
    values: Mapping[str, GridValueFunction]
    bounds: StepBounds
    safe: Tensor
    clear: list[Tensor]
    im: ImProof
    im_window: Tensor
    im_cells: Tensor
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

    def step(self, value: GridValueFunction, t: float, t_end: float, s: float, next_level: float, finish: bool
             ) -> tuple[float, Tensor, int, int, int]:
        """Step from value time ``t`` (forward time ``s``) to ``t_end`` (``t + delta``, the next step's start):
        ``(L, table, binding, reason, relevant)``. The cells that neither pass whatever the control nor are
        handed to ``I_M`` get their bound (:meth:`StepBounds.landing_bound`) in the order of their least
        corner, until the level lies below the least corner of every cell still without one (those fail at
        every level they meet, so they could only have lowered it)."""
        bounds, margin = self.bounds, self.margin
        start, end = self.nodes(value, t), self.nodes(value, t_end)
        safe = self.safe
        for j, clear in enumerate(self.clear):
            if s < self.problem.avoid_times[j + 1] and s + bounds.delta > self.problem.avoid_times[j]:
                safe = safe & clear
        least = bounds.cells.corner_min(start).reshape(-1)
        choice = bounds.descent(bounds.cells.gradient_ranges(end))
        inside = bounds.window_max(end) <= next_level - margin
        handed = torch.zeros_like(inside)
        if finish:  # in I_M at the step's end: I_M's table from the next step; at its start: from this one
            inside |= self.im_window <= self.im.level - margin
            handed = self.im_cells <= self.im.level - margin
        rows = torch.arange(choice.numel())
        inside &= safe[rows, choice]
        tau = torch.where(inside | handed, torch.inf, -torch.inf).to(least.dtype)
        open_cells = (~inside & ~handed & safe.any(-1)).nonzero().squeeze(-1)
        order = open_cells[least[open_cells].argsort()]
        below = torch.nextafter(least, torch.full_like(least, -torch.inf))
        done, count = 0, max(1, int((least[order] <= next_level).sum()))
        while True:  # a cell without a bound caps the level just below its least corner: bound more if it binds
            flat = order[done:count]
            if flat.numel():
                tau[flat], choice[flat] = self.thresholds(start, end, flat, safe[flat], next_level)
            done = count
            level, binding, reason = _level(tau, least, start.max() + 1)
            if done >= order.numel() or level < float(below[order[done]]):
                break
            count = min(order.numel(), 2 * count)
        meets = least <= level
        table = torch.where(meets, choice.to(torch.uint8), torch.full_like(choice, NOT_PROVEN, dtype=torch.uint8))
        return level, table.reshape(bounds.cells.shape), binding, reason, int(meets.sum())

    def thresholds(self, start: Tensor, end: Tensor, flat: Tensor, safe: Tensor, next_level: float
                   ) -> tuple[Tensor, Tensor]:
        """``(tau, control)`` ``(S,)`` for the cells ``flat`` whose safe controls are ``safe`` ``(S, U)``: with
        ``M`` of :meth:`StepBounds.landing_bound`, a cell passes at ``L`` with ``(u, lambda)`` when ``M + lambda L
        <= L' - margin``, so ``tau = max (L' - margin - M) / lambda`` (``lambda = 0``: every level, or none)."""
        multipliers = self.multipliers
        bound = self.bounds.landing_bound(start, end, flat, multipliers)
        room = next_level - self.margin - torch.where(safe.unsqueeze(-1), bound, torch.full_like(bound, torch.inf))
        any_level = torch.where(room >= 0, torch.inf, -torch.inf)
        per_multiplier = torch.where(multipliers > 0, room / multipliers.clamp(min=1e-300), any_level)
        return per_multiplier.max(-1).values.max(-1)

    def handover(self, end: Tensor, after: Tensor, after_level: float, target) -> float:
        """The level of a value whose end nodes ``end`` hand over to nodes ``after`` proven at ``after_level``
        (and, with a target set, must lie in it)."""
        cells = self.bounds.cells
        tau = after_level - self.margin - cells.corner_max(after - end).reshape(-1)
        if target is not None:
            states = cells.grid.states(dtype=torch.float64)
            tau = torch.minimum(tau, -self.margin - cells.corner_max(target.target_function(states) - end).reshape(-1))
        return _level(tau, cells.corner_min(end).reshape(-1), end.max() + 1)[0]


def _forever_safe(problem: Problem, bounds: StepBounds) -> Tensor:
    """``(C, U)`` bool: the cells and controls whose sweep is inside the grid (:attr:`StepBounds.valid`) and
    clear of the forever obstacle."""
    if problem.forever_obstacle is None:
        return bounds.valid
    return bounds.valid & bounds.clear(problem.forever_obstacle)


def _bounds(problem: Problem, factor: int, controls: Tensor, delta: float) -> StepBounds:
    return StepBounds.build(problem, CellGrid(problem.grid.refined(factor)), delta, controls)


def _setup(problem: Problem, values: Mapping[str, GridValueFunction], settings: ProofSettings) -> _Sweep:
    controls = candidate_controls(problem.dynamics, settings.control_levels)
    concave = [i + 1 for i, target in enumerate(problem.targets) if not is_convex(target)]
    if concave:
        raise ValueError(f"ras.mode=sound proves targets whose function is convex (balls, boxes, their "
                         f"intersections); target(s) {concave} of {problem.name} are not")
    largest = max(float(v.values.abs().max()) for v in values.values())
    margin = settings.float_margin * (1 + largest) + 4 * max(v.storage_error for v in values.values())
    l_star = values["finish"].meta.get("im_level")
    if l_star is None:
        raise ValueError("the finish value carries no I_M level (meta['im_level']); solve it again")
    rclvf = values["rclvf"].frame(0.0)
    delta = proof_step(problem, controls, settings.held_cells)
    im_bounds = _bounds(problem, settings.im_refine, controls, delta / im_substeps(problem, controls, delta, settings))
    im = prove_im(im_bounds, refined_nodes(problem.grid, rclvf, settings.im_refine), _forever_safe(problem, im_bounds),
                  float(l_star), margin, problem.hat_gamma, settings.multiplier_values())
    bounds = _bounds(problem, settings.refine, controls, delta)
    clear = [bounds.clear(obstacle) for obstacle in problem.obstacles]
    im_nodes = refined_nodes(problem.grid, rclvf, settings.refine)
    return _Sweep(problem, values, bounds, _forever_safe(problem, bounds), clear, im,
                  bounds.window_max(im_nodes), bounds.cells.corner_max(im_nodes).reshape(-1), im_nodes, margin,
                  settings.refine, settings.multiplier_values())


def prove(problem: Problem, values: Mapping[str, GridValueFunction], settings: ProofSettings) -> Proof:
    """Prove robust mode's values ``values`` (``chain_i``, ``finish``, ``rclvf``, grid values on the problem's
    grid) for every disturbance signal (module docstring)."""
    began = time.perf_counter()
    sweep = _setup(problem, values, settings)
    delta = sweep.bounds.delta
    q = problem.num_targets
    total = round((problem.reach_times[-1] + problem.finish_horizon) / delta)
    shape = sweep.bounds.cells.shape
    tables = torch.full((total, *shape), NOT_PROVEN, dtype=torch.uint8)
    levels, times = torch.full((total,), -math.inf, dtype=torch.float64), torch.zeros(total, dtype=torch.float64)
    binding, reason, relevant = (torch.full((total,), -1, dtype=torch.int64) for _ in range(3))
    names: list[str] = [""] * total
    deadline_levels = torch.full((q,), -math.inf, dtype=torch.float64)
    if sweep.im.level is None:
        return Proof(delta, sweep.bounds.controls, tuple(names), times, levels, deadline_levels, -math.inf, tables,
                     sweep.im, sweep.margin, binding, reason, relevant, settings, time.perf_counter() - began)
    finish = values["finish"]
    end_level = sweep.handover(sweep.nodes(finish, 0.0), sweep.im_nodes, sweep.im.level, None)
    next_level = end_level
    for phase in range(q + 1, 0, -1):
        name = "finish" if phase == q + 1 else f"chain_{phase}"
        value = values[name]
        start, deadline = problem.value_window(name)
        first, last = round(start / delta), round(deadline / delta)
        for k in range(last - 1, first - 1, -1):
            t = k * delta - deadline
            t_end = min((k + 1) * delta - deadline, 0.0)
            level, table, binding[k], reason[k], relevant[k] = sweep.step(value, t, t_end, k * delta, next_level,
                                                                           phase == q + 1)
            levels[k], times[k], tables[k], names[k] = level, t, table, name
            next_level = level
        if phase > 1:
            before = values[f"chain_{phase - 1}"]
            next_level = sweep.handover(sweep.nodes(before, 0.0), sweep.nodes(value, start - deadline), next_level,
                                           problem.targets[phase - 2])
            deadline_levels[phase - 2] = next_level
    return Proof(delta, sweep.bounds.controls, tuple(names), times, levels, deadline_levels, end_level, tables,
                 sweep.im, sweep.margin, binding, reason, relevant, settings, time.perf_counter() - began)
