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
(:func:`dependency`, :func:`solve_order`). The grid solver (:func:`solve_chained`) and the trainer
(``neural-ras-train``, :mod:`neural_ras.neural.terminals`) build a chained value's target from
one node field, :func:`target_field`, of any value function it is chained to: a grid value or a network.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import torch
from torch import Tensor

from neural_ras.domain import Grid
from neural_ras.dynamics import resolved_control_reserve, with_control_reserve
from neural_ras.grid.settings import SolverSettings
from neural_ras.grid.solver import solve_reach_avoid, solve_reach_tube
from neural_ras.grid.value_function import GridValueFunction
from neural_ras.problem import Problem
from neural_ras.propagation.im_level import IM_REFINE, compute_im_level
from neural_ras.runtime import DEFAULT_RUNTIME, Runtime
from neural_ras.value import ValueFunction, ValueName


@dataclass(frozen=True)
class ChainedTarget:
    """A robust value's target from the value it is chained to (:func:`target_field`).

    Attributes:
        values: ``(*shape)`` node field on the problem grid (``<= 0``: where the rest of the task is
            robustly reachable, with the margin).
        im_level: ``l*`` of the finish target (None for ``chain_i``).
    """

    values: Tensor
    im_level: float | None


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


def margin_field(value: ValueFunction, grid: Grid, t: float, cells: float) -> tuple[Tensor, Tensor]:
    """``(W, m)`` at the nodes ``(*shape)`` of ``grid``: ``W = value`` at value time ``t`` and its margin
    ``m = cells * sum_d |dW/dx_d| h_d + 1e-6`` (``h`` the spacings of ``grid``). A grid value on ``grid``
    gives its stored node gradients (interpolated in time); any other value (a network, a grid value on
    another grid) is evaluated at the nodes."""
    if getattr(value, "grid", None) == grid:  # node values on this grid: their stored gradients
        packed = value.packed_frame(t)
        values, grads = packed[..., 0], packed[..., 1:]
    else:
        nodes = grid.states(dtype=torch.float64).reshape(-1, grid.ndim)
        flat, flat_grads, _ = value.evaluate(nodes, t)
        values, grads = flat.reshape(grid.shape), flat_grads.reshape(*grid.shape, grid.ndim)
    spacing = torch.tensor(grid.spacings, dtype=grads.dtype, device=grads.device)
    margin = cells * (grads.abs() * spacing).sum(-1) + ABS_MARGIN
    return values, margin


def target_field(problem: Problem, name: str | ValueName, source: ValueFunction, cells: float) -> ChainedTarget:
    """The node field of robust value ``name``'s target on ``problem.grid`` from the value it is chained to
    (``source``, :func:`dependency`): ``finish``: ``V_gamma - l* + m`` (``l*`` the R-CLVF's ``I_M`` level,
    :func:`finish_level`); ``chain_i``: ``W + m`` with ``W`` at the start of its window (the own target
    function ``r_i`` is not part of it: the target is ``max(r_i, field)``). ``cells``: the margin's
    ``chain_margin_cells``. The grid solver and the trainer build their targets from this one field."""
    parsed = problem.check_value_name(name)
    needed = dependency(problem, parsed)
    if needed is None:
        raise ValueError(f"{str(parsed)!r} is not a chained value (expected chain_<i> or finish)")
    if parsed.family == "finish":
        level = finish_level(problem, source)
        values, margin = margin_field(source, problem.grid, 0.0, cells)
        return ChainedTarget(values - level + margin, level)
    window = problem.value_window(needed)
    values, margin = margin_field(source, problem.grid, window[0] - window[1], cells)
    return ChainedTarget(values + margin, None)


def finish_level(problem: Problem, rclvf: ValueFunction) -> float:
    """``l*``, the ``I_M`` level of the finish target (an :class:`~neural_ras.propagation.EmptyIMError`
    when the R-CLVF has none: then nothing can finish robustly)."""
    dtype = rclvf.dtype if getattr(rclvf, "grid", None) is not None else torch.float64
    return compute_im_level(problem, rclvf, IM_REFINE, dtype)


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
    runtime: Runtime = DEFAULT_RUNTIME,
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
    reserve = resolved_control_reserve(problem.dynamics, settings.control_reserve)
    meta = {"problem": problem.name, "name": str(parsed), "chained_to": needed,
            "chain_margin_cells": settings.chain_margin_cells, "control_reserve": reserve}
    field = target_field(problem, parsed, source, settings.chain_margin_cells)
    if parsed.family == "finish":
        target = field.values.to(states)
        meta["im_level"] = field.im_level
        frame_dt = problem.finish_frame_step
    else:
        own = problem.targets[parsed.index - 1].target_function(states)
        target = torch.maximum(own, field.values.to(states))
        frame_dt = problem.frame_dt
    start, deadline = problem.value_window(parsed)
    common = {"horizon": deadline - start, "frame_dt": frame_dt, "settings": settings, "runtime": runtime,
              "progress": progress, "meta": meta, "at_deadline": parsed.family == "chain"}
    obstacle = problem.robust_obstacle_function(states)
    dynamics = with_control_reserve(problem.dynamics, reserve)
    if obstacle is None:
        return solve_reach_tube(dynamics, problem.grid, target, **common)
    return solve_reach_avoid(dynamics, problem.grid, target, obstacle, **common)
