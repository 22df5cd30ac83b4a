"""A problem's values on its grid: the ground truth, solved by name or read back from files.

:func:`solve_value` maps one of a :class:`~neural_ras.problem.Problem`'s value names to the grid
solver (:mod:`neural_ras.grid`, which knows nothing of problems): target ``i``'s ``r_i`` for
``reach_i``, obstacle ``j``'s ``c_j`` for ``avoid_j``, the forever obstacle's ``c`` for
``avoid_forever``, ``l = ||x - p||`` for the R-CLVF, target 1 against the forever obstacle (else
obstacle 1) for the classic ``reach_avoid`` value, and robust mode's chained values from the values
they are chained to (:mod:`neural_ras.chaining`). :func:`load_grid_values` reads the files
``neural-ras-grid`` writes (``<folder>/<name>.npz``), solving and saving the missing ones.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from pathlib import Path

from torch import Tensor

from neural_ras.chaining import solve_chained, solve_order
from neural_ras.grid.boundary import warn_if_touches_edge
from neural_ras.grid.rclvf import solve_rclvf
from neural_ras.grid.settings import SolverSettings
from neural_ras.grid.solver import solve_avoid, solve_avoid_forever, solve_reach_avoid, solve_reach_tube
from neural_ras.grid.value_function import GridValueFunction
from neural_ras.problem import Problem
from neural_ras.value import ValueName

log = logging.getLogger(__name__)


def _set_field(problem: Problem, name: ValueName, states: Tensor, label: str) -> Tensor:
    """A target's ``r`` (reach) or an obstacle's ``c`` (avoid, avoid_forever) at the grid nodes, after
    warning when the set touches the domain edge (its values there rest on the boundary extrapolation)."""
    if name.family == "reach":
        r = problem.targets[name.index - 1].target_function(states)
        warn_if_touches_edge(r, problem.grid, label)
        return r
    obstacle = problem.forever_obstacle if name.family == "avoid_forever" else problem.obstacles[name.index - 1]
    c = obstacle.obstacle_function(states)
    warn_if_touches_edge(-c, problem.grid, label)
    return c


def solve_value(
    problem: Problem,
    name: str | ValueName,
    settings: SolverSettings,
    progress: bool = False,
    dependencies: Mapping[str, GridValueFunction] | None = None,
) -> GridValueFunction:
    """Solve one of the problem's values: ``reach_i``, ``avoid_j``, ``avoid_forever``, ``rclvf``, the
    robust ``chain_i`` and ``finish`` (:mod:`neural_ras.chaining`; from ``dependencies``, which must hold
    the value each is chained to) or ``reach_avoid`` (target 1 against the forever obstacle, else
    obstacle 1, over target 1's horizon)."""
    parsed = problem.check_value_name(name, allow_reach_avoid=True)
    if parsed.family in ("chain", "finish"):
        return solve_chained(problem, parsed, settings, dependencies or {}, progress)
    grid, dyn = problem.grid, problem.dynamics
    states = grid.states(dtype=settings.torch_dtype, device=settings.device)
    common = {"frame_dt": problem.frame_dt, "settings": settings, "progress": progress,
              "meta": {"problem": problem.name, "name": str(parsed)}}
    if parsed.family == "reach":
        r = _set_field(problem, parsed, states, f"{problem.name} target {parsed.index}")
        return solve_reach_tube(dyn, grid, r, horizon=problem.reach_horizon(parsed.index), **common)
    if parsed.family == "avoid":
        c = _set_field(problem, parsed, states, f"{problem.name} obstacle {parsed.index}")
        return solve_avoid(dyn, grid, c, horizon=problem.avoid_horizon(parsed.index), **common)
    if parsed.family == "avoid_forever":
        c = _set_field(problem, parsed, states, f"{problem.name} forever obstacle")
        return solve_avoid_forever(dyn, grid, c, **common)
    if parsed.family == "rclvf":
        dist = problem.poi_distance(states)
        return solve_rclvf(dyn, grid, dist, gamma=problem.gamma, offset=problem.rclvf_offset, **common)
    if problem.forever_obstacle is not None:
        obstacle = ValueName("avoid_forever")
    elif problem.num_obstacles:
        obstacle = ValueName("avoid", 1)
    else:
        raise ValueError(f"problem {problem.name!r} has no obstacle for a reach-avoid value")
    r = _set_field(problem, ValueName("reach", 1), states, f"{problem.name} target 1")
    c = _set_field(problem, obstacle, states, f"{problem.name} {str(obstacle).replace('_', ' ')} obstacle")
    return solve_reach_avoid(dyn, grid, r, c, horizon=problem.reach_horizon(1), **common)


def selected_names(
    problem: Problem, names: Sequence[str] | None = None, reach_avoid: bool = False, mode: str = "paper"
) -> list[str]:
    """``names`` checked against the problem (every one of ``problem.value_names(mode)`` when None), with
    ``reach_avoid`` appended when asked, in solve order (a chained value after the values it is chained
    to, which are added: :func:`neural_ras.chaining.solve_order`); a ValueError names an unknown one before
    anything is solved."""
    chosen = list(problem.value_names(mode) if names is None else names)
    for name in chosen:
        problem.check_value_name(name, allow_reach_avoid=True)
    if reach_avoid and "reach_avoid" not in chosen:
        chosen.append("reach_avoid")
    return solve_order(problem, chosen)


def compute_problem_values(
    problem: Problem,
    settings: SolverSettings,
    *,
    names: Sequence[str] | None = None,
    mode: str = "paper",
    reach_avoid: bool = False,
    progress: bool = False,
) -> dict[str, GridValueFunction]:
    """The values ``names`` (default: every value Algorithm 1 needs in ``mode``) and the values they are
    chained to, in solve order (:func:`selected_names`; ``reach_avoid`` last if asked)."""
    out: dict[str, GridValueFunction] = {}
    for name in selected_names(problem, names, reach_avoid, mode):
        out[name] = solve_value(problem, name, settings, progress, dependencies=out)
    return out


def load_grid_values(
    problem: Problem, grid_dir: str | Path, solver: SolverSettings | None = None, mode: str = "paper"
) -> dict[str, GridValueFunction]:
    """Load ``<grid_dir>/<name>.npz`` for every ``problem.value_names(mode)``; missing ones are solved
    with ``solver`` (chained ones from the values they are chained to, loaded or solved first) and saved
    there (a ValueError if ``solver`` is None). Grids must match the problem's."""
    grid_dir = Path(grid_dir)
    out: dict[str, GridValueFunction] = {}
    for name in solve_order(problem, problem.value_names(mode)):
        path = grid_dir / f"{name}.npz"
        if path.is_file():
            vf = GridValueFunction.load(path)
            if vf.grid.lo != problem.grid.lo or vf.grid.hi != problem.grid.hi or vf.grid.shape != problem.grid.shape:
                raise ValueError(
                    f"{path} is on grid [{list(vf.grid.lo)}, {list(vf.grid.hi)}] x {list(vf.grid.shape)}, the "
                    f"problem's grid is [{list(problem.grid.lo)}, {list(problem.grid.hi)}] x "
                    f"{list(problem.grid.shape)}; pass the same grid.* overrides as to neural-ras-grid"
                )
        elif solver is None:
            raise ValueError(f"value file {path} is missing and no solver settings were given")
        else:
            log.info("%s missing: solving it", path)
            vf = solve_value(problem, name, solver, dependencies=out)
            vf.save(path)
        out[name] = vf
    return out
