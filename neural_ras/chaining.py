"""Robust mode's values: each target's value chained to the rest of the task, and the finish value.

Algorithm 1's reach ACS of target ``i`` does not look ahead: under one disturbance signal a state
meets target ``i`` at its deadline at a point from which target ``i + 1`` can still be reached, under
another at a point from which it cannot (the paper's proof of Theorem 1 follows one trajectory). The
chained values close that gap by solving the task backwards, each target's set cut down to where the
next value is good:

* ``finish``: enter ``I_M = {V_gamma < l*}`` within ``finish_horizon`` seconds after the last deadline
  while avoiding the forever obstacle, robustly: the reach-avoid value of the target
  ``V_gamma(x) - l* + m(x) <= 0`` (``I_M`` with a margin) against the obstacle ``c``
  (:meth:`~neural_ras.problem.Problem.robust_obstacle_function`: the forever obstacle and a strip
  along the grid's edge, which a state must not leave);
* ``chain_q`` (the last target): be in target ``q`` at its deadline inside ``{finish(., start) <= -m}``,
  avoiding the forever obstacle until then: target function ``max(r_q, W + m)`` with ``W`` the finish
  value at the start of its window, held at the deadline only (``at_deadline`` of the solver: no
  ``min`` with the target function after each step). A reach *tube* would say a state that passes
  through the target early is done, while the task checks the target at the deadline: inside the
  target the tube equals the target function, rises along every trajectory that must stay there, and
  its half-space then empties (on the Dubins car, whose heading the target function ignores, it
  steers straight out of the target); the deadline value knows the state must be kept in;
* ``chain_i``: the same with ``W = chain_{i+1}`` at the start of window ``i + 1``.

``m(x) = chain_margin_cells * sum_d |dW/dx_d(x)| h_d + 1e-6`` (``SolverSettings.chain_margin_cells``):
``W`` known at nodes only is trusted to within that many cells of its own variation. A state that
keeps its chained value ``<= 0`` through every window therefore meets each target at its deadline in
the chained set, so whatever the disturbance did so far, the next window starts robustly reachable;
``I_M`` (clear of the obstacle and invariant under the stabilize ACS) ends the task. The reach-avoid
form, against the forever obstacle, makes the one half-space of each phase guarantee both the
reach and the avoid part, where the paper intersects a pure reach ACS with the avoid ACS (which can
empty). Windowed obstacles keep their own avoid values and half-spaces.

Solve order is backwards: ``rclvf`` -> ``finish`` -> ``chain_q`` -> ... -> ``chain_1``
(:func:`dependency`, :func:`solve_order`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import torch
from torch import Tensor

from neural_ras.dynamics import with_control_reserve
from neural_ras.grid.settings import SolverSettings
from neural_ras.grid.solver import solve_reach_avoid, solve_reach_tube
from neural_ras.grid.value_function import GridValueFunction
from neural_ras.problem import Problem
from neural_ras.propagation.im_level import compute_im_level
from neural_ras.value import ValueName

IM_REFINE = 2
"""The finish target's ``I_M`` level is computed on the problem grid refined this many times per dim
(:func:`~neural_ras.propagation.im_level.compute_im_level`); robust runs accept at that same level."""
ABS_MARGIN = 1e-6


def dependency(problem: Problem, name: str | ValueName) -> str | None:
    """The value a robust value is solved from: ``chain_i`` -> ``chain_{i+1}`` (``finish`` for the
    last target), ``finish`` -> ``rclvf``; None for every other value."""
    parsed = problem.check_value_name(name, allow_reach_avoid=True)
    if parsed.family == "finish":
        return "rclvf"
    if parsed.family == "chain":
        return "finish" if parsed.index == problem.num_targets else f"chain_{parsed.index + 1}"
    return None


def solve_order(problem: Problem, names: Sequence[str]) -> list[str]:
    """``names`` with every dependency (:func:`dependency`) placed, and added, before its dependents."""
    order: list[str] = []

    def place(name: str) -> None:
        if name in order:
            return
        needed = dependency(problem, name)
        if needed is not None:
            place(needed)
        order.append(name)

    for name in names:
        place(name)
    return order


def margin_field(value: GridValueFunction, t: float, cells: float) -> tuple[Tensor, Tensor]:
    """``(W, m)`` at the grid nodes ``(*shape)``: ``W = value`` at value time ``t`` and its margin
    ``m = cells * sum_d |dW/dx_d| h_d + 1e-6`` (from the stored node gradients, interpolated in time)."""
    packed = value.packed_frame(t)
    spacing = torch.tensor(value.grid.spacings, dtype=packed.dtype, device=packed.device)
    margin = cells * (packed[..., 1:].abs() * spacing).sum(-1) + ABS_MARGIN
    return packed[..., 0], margin


def finish_level(problem: Problem, rclvf: GridValueFunction) -> float:
    """``l*``, the ``I_M`` level of the finish target (an :class:`~neural_ras.propagation.EmptyIMError`
    when the R-CLVF has none: then nothing can finish robustly)."""
    return compute_im_level(problem, rclvf, IM_REFINE, rclvf.dtype)


def _check_grid(problem: Problem, name: str, value: GridValueFunction) -> None:
    if value.grid != problem.grid:
        raise ValueError(f"the chained value {name!r} needs {dependency(problem, name)!r} on the problem's grid "
                         f"{problem.grid.shape}, got one on {value.grid.shape}")


def solve_chained(
    problem: Problem,
    name: str | ValueName,
    settings: SolverSettings,
    dependencies: Mapping[str, GridValueFunction],
    progress: bool = False,
) -> GridValueFunction:
    """Solve robust value ``name`` (``chain_i`` or ``finish``) from the value it depends on
    (``dependencies[dependency(problem, name)]``, a grid value on the problem's grid)."""
    parsed = problem.check_value_name(name)
    needed = dependency(problem, parsed)
    if needed is None:
        raise ValueError(f"{str(parsed)!r} is not a chained value (expected chain_<i> or finish)")
    if needed not in dependencies:
        raise ValueError(f"solving {str(parsed)!r} needs the value {needed!r} first (solve order: "
                         f"{solve_order(problem, [str(parsed)])})")
    source = dependencies[needed]
    _check_grid(problem, str(parsed), source)
    states = problem.grid.states(dtype=settings.torch_dtype, device=settings.device)
    meta = {"problem": problem.name, "name": str(parsed), "chained_to": needed,
            "chain_margin_cells": settings.chain_margin_cells, "control_reserve": settings.control_reserve}
    if parsed.family == "finish":
        level = finish_level(problem, source)
        values, margin = margin_field(source, 0.0, settings.chain_margin_cells)
        target = values.to(states) - level + margin.to(states)
        meta["im_level"] = level
        frame_dt = problem.finish_frame_step
    else:
        window = problem.value_window(needed)
        values, margin = margin_field(source, window[0] - window[1], settings.chain_margin_cells)
        own = problem.targets[parsed.index - 1].target_function(states)
        target = torch.maximum(own, values.to(states) + margin.to(states))
        frame_dt = problem.frame_dt
    start, deadline = problem.value_window(parsed)
    common = {"horizon": deadline - start, "frame_dt": frame_dt, "settings": settings, "progress": progress,
              "meta": meta, "at_deadline": parsed.family == "chain"}
    obstacle = problem.robust_obstacle_function(states)
    dynamics = with_control_reserve(problem.dynamics, settings.control_reserve)
    if obstacle is None:
        return solve_reach_tube(dynamics, problem.grid, target, **common)
    return solve_reach_avoid(dynamics, problem.grid, target, obstacle, **common)
