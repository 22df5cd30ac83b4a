"""A problem's values on its grid: the ground truth, solved by name or read back from files.

:func:`solve_value` maps one of a :class:`~neural_ras.problem.Problem`'s value names to the grid
solver (:mod:`neural_ras.grid`, which knows nothing of problems): target ``i``'s ``r_i`` for
``reach_i``, obstacle ``j``'s ``c_j`` for ``avoid_j``, the forever obstacle's ``c`` for
``avoid_forever``, ``l = ||x - p||`` for the R-CLVF, target 1 against the forever obstacle (else
obstacle 1) for the classic ``reach_avoid`` value, and robust mode's chained values from the values
they are chained to (:mod:`neural_ras.chaining`). :func:`load_grid_values` reads the files
``neural-ras-grid`` writes (``<folder>/<name>.npz``), solving and saving the missing ones.

Every solved value carries in ``meta["fingerprint"]`` a JSON record of everything it was solved from
(:func:`value_fingerprint`: the problem and value names, the set's definition, the horizon, the
dynamics, gamma and offset for the R-CLVF, ``frame_dt``, the grid and the solver settings that change
its numbers, for the R-CLVF with the sets its convergence region is read from). :func:`load_grid_values`
refuses a file whose fingerprint differs from what the current problem and solver would produce, naming the
differing fields and the command that re-solves it.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import torch
from torch import Tensor

from neural_ras.chaining import dependency, solve_chained, solve_order
from neural_ras.dynamics import resolved_control_reserve
from neural_ras.grid.boundary import warn_if_touches_edge
from neural_ras.grid.rclvf import READ_CELLS, ReadRegion, solve_rclvf
from neural_ras.grid.settings import SolverSettings
from neural_ras.grid.solver import solve_avoid, solve_avoid_forever, solve_reach_avoid, solve_reach_tube
from neural_ras.grid.storage import DEFAULT_STORAGE, ValueStorage
from neural_ras.grid.value_function import GridValueFunction
from neural_ras.io import check_writable, json_ready
from neural_ras.problem import EDGE_CELLS, Problem
from neural_ras.propagation.modes import PaperMode
from neural_ras.runtime import DEFAULT_RUNTIME, Runtime
from neural_ras.value import STATIONARY_KINDS, ValueName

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


def _obstacle_of_reach_avoid(problem: Problem) -> ValueName:
    """The obstacle of the classic reach-avoid value: the forever obstacle, else obstacle 1."""
    if problem.forever_obstacle is not None:
        return ValueName("avoid_forever")
    if problem.num_obstacles:
        return ValueName("avoid", 1)
    raise ValueError(f"problem {problem.name!r} has no obstacle for a reach-avoid value")


def _value_inputs(problem: Problem, name: ValueName) -> dict[str, Any]:
    """The problem's data value ``name`` is solved from (sets by their repr, horizon, R-CLVF parameters;
    for a chained value its window, its own target held at the deadline, the robust obstacle and the value it
    is chained to)."""
    if name.chained:
        chain = name.family == "chain"
        own = {"target": repr(problem.targets[name.index - 1]), "target_at": "deadline"} if chain else {}
        return {**own, "window": problem.value_window(name), "forever_obstacle": repr(problem.forever_obstacle),
                "edge_cells": EDGE_CELLS, "frame_dt": problem.finish_frame_step if name.family == "finish" else None}
    if name.family == "reach":
        return {"target": repr(problem.targets[name.index - 1]), "horizon": problem.reach_horizon(name.index)}
    if name.family == "avoid":
        return {"obstacle": repr(problem.obstacles[name.index - 1]), "horizon": problem.avoid_horizon(name.index)}
    if name.family == "avoid_forever":
        return {"obstacle": repr(problem.forever_obstacle)}
    if name.family == "rclvf":
        return {"poi": problem.poi, "norm_dims": problem.norm_dims, "gamma": problem.gamma,
                "offset": problem.rclvf_offset}
    obstacle = _obstacle_of_reach_avoid(problem)
    obstacle_set = problem.forever_obstacle if obstacle.family == "avoid_forever" else problem.obstacles[0]
    return {"target": repr(problem.targets[0]), "obstacle": repr(obstacle_set), "horizon": problem.reach_horizon(1)}


def _solver_inputs(problem: Problem, name: ValueName, settings: SolverSettings) -> dict[str, Any]:
    """The solver settings that change value ``name``'s numbers (the preset by the scheme and order it
    resolves to; the convergence test only for converged kinds; cap, offset margin and convergence region only
    for the R-CLVF)."""
    out: dict[str, Any] = {"scheme": settings.resolved_scheme, "rk_order": settings.resolved_rk_order,
                           "dissipation": settings.dissipation, "cfl": settings.cfl, "dtype": settings.dtype}
    if name.family in STATIONARY_KINDS:
        out.update(convergence_tol=settings.convergence_tol, max_horizon=settings.max_horizon)
    if name.chained:
        reserve = resolved_control_reserve(problem.dynamics, settings.control_reserve)
        out.update(chain_margin_cells=settings.chain_margin_cells, control_reserve=reserve)
    if name.family == "rclvf":
        out["divergence_cap"] = settings.divergence_cap
        if problem.rclvf_offset is None:
            out["offset_margin"] = settings.offset_margin
        out["rclvf_convergence"] = _convergence_inputs(problem, settings)
    return out


def _convergence_inputs(problem: Problem, settings: SolverSettings) -> dict[str, Any]:
    """Where the R-CLVF's convergence is tested: the rule, and for ``"read"`` what the region is built from
    (:func:`read_region`)."""
    if settings.rclvf_convergence == "grid":
        return {"rule": "grid"}
    last = repr(problem.targets[-1]) if problem.num_targets else None
    return {"rule": settings.rclvf_convergence, "cells": READ_CELLS, "last_target": last,
            "forever_obstacle": repr(problem.forever_obstacle)}


def read_region(problem: Problem, states: Tensor) -> ReadRegion:
    """Where a RAS run reads the problem's R-CLVF, at the grid nodes ``states (*shape, n)``
    (:class:`~neural_ras.grid.rclvf.ReadRegion`): ``start``, the last target's nodes with one cell's allowance
    (``r <= sum_d max |r(next node along d) - r|``, so every node of a cell that meets the target counts); and
    ``binding``, the nodes in the forever obstacle (``c >= 0``) or on the grid's non-periodic edge, those that
    bound ``I_M`` (:func:`~neural_ras.propagation.compute_im_level`)."""
    grid = problem.grid
    start = torch.zeros(grid.shape, dtype=torch.bool, device=states.device)
    if problem.num_targets:
        r = problem.targets[-1].target_function(states)
        allowance = sum(float(torch.diff(r, dim=d).abs().max()) for d in range(grid.ndim) if grid.shape[d] > 1)
        start = r <= allowance
    binding = torch.zeros_like(start)
    if problem.forever_obstacle is not None:
        binding |= problem.forever_obstacle.obstacle_function(states) >= 0
    for d in range(grid.ndim):
        if not grid.is_periodic(d):
            binding |= (states[..., d] <= grid.lo[d]) | (states[..., d] >= grid.hi[d])
    return ReadRegion(start, binding)


def value_fingerprint(
    problem: Problem, name: str | ValueName, settings: SolverSettings | None
) -> dict[str, Any]:
    """A JSON-ready record of everything value ``name`` of ``problem`` is solved from: ``problem``,
    ``value``, the value's own inputs (its set's repr and horizon; for the R-CLVF ``poi``, ``norm_dims``,
    ``gamma`` and ``offset``), ``dynamics`` (registry name, parameters and repr), ``frame_dt``, ``grid``
    and ``solver`` (left out when ``settings`` is None). Two solves with equal fingerprints give the
    same numbers. New inputs of a value (e.g. a target given by another value) go in :func:`_value_inputs`."""
    parsed = problem.check_value_name(name, allow_reach_avoid=True)
    grid = problem.grid
    record: dict[str, Any] = {
        "problem": problem.name,
        "value": str(parsed),
        **_value_inputs(problem, parsed),
        "dynamics": {"system": dict(problem.system), "repr": repr(problem.dynamics)},
        "frame_dt": problem.frame_dt,
        "grid": {"lo": grid.lo, "hi": grid.hi, "shape": grid.shape, "periodic_dims": grid.periodic_dims},
    }
    if settings is not None:
        record["solver"] = _solver_inputs(problem, parsed, settings)
    needed = dependency(problem, parsed) if parsed.chained else None
    if needed is not None:
        record["chained_to"] = value_fingerprint(problem, needed, settings)
    return json_ready(record)


def fingerprint_differences(
    stored: Mapping[str, Any], expected: Mapping[str, Any], prefix: str = "", ignore: Sequence[str] = ()
) -> list[str]:
    """The dotted keys of ``expected`` whose value in ``stored`` differs or is missing, each as
    ``"key: file X, expected Y"`` (keys only ``stored`` has are not compared, nor keys named in ``ignore`` at
    any level)."""
    out = []
    for key, want in expected.items():
        label = f"{prefix}{key}"
        if key in ignore:
            continue
        if key not in stored:
            out.append(f"{label}: missing in the file, expected {want!r}")
        elif isinstance(want, Mapping) and isinstance(stored[key], Mapping):
            out += fingerprint_differences(stored[key], want, f"{label}.", ignore)
        elif stored[key] != want:
            out.append(f"{label}: file {stored[key]!r}, expected {want!r}")
    return out


def solve_value(
    problem: Problem,
    name: str | ValueName,
    settings: SolverSettings,
    progress: bool = False,
    dependencies: Mapping[str, GridValueFunction] | None = None,
    runtime: Runtime = DEFAULT_RUNTIME,
) -> GridValueFunction:
    """Solve one of the problem's values: ``reach_i``, ``avoid_j``, ``avoid_forever``, ``rclvf``, the
    robust ``chain_i`` and ``finish`` (:mod:`neural_ras.chaining`; from ``dependencies``, which must hold
    the value each is chained to) or ``reach_avoid`` (target 1 against the forever obstacle, else
    obstacle 1, over target 1's horizon), on ``runtime``'s threads and compile policy."""
    parsed = problem.check_value_name(name, allow_reach_avoid=True)
    if parsed.chained:
        vf = solve_chained(problem, parsed, settings, dependencies or {}, progress, runtime)
        vf.meta["fingerprint"] = value_fingerprint(problem, parsed, settings)
        return vf
    grid, dyn = problem.grid, problem.dynamics
    states = grid.states(dtype=settings.torch_dtype, device=settings.device)
    meta = {"problem": problem.name, "name": str(parsed), "fingerprint": value_fingerprint(problem, parsed, settings)}
    common = {"frame_dt": problem.frame_dt, "settings": settings, "runtime": runtime, "progress": progress,
              "meta": meta}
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
        region = read_region(problem, states) if settings.rclvf_convergence == "read" else None
        return solve_rclvf(dyn, grid, dist, gamma=problem.gamma, offset=problem.rclvf_offset, region=region,
                           **common)
    obstacle = _obstacle_of_reach_avoid(problem)
    r = _set_field(problem, ValueName("reach", 1), states, f"{problem.name} target 1")
    c = _set_field(problem, obstacle, states, f"{problem.name} {str(obstacle).replace('_', ' ')} obstacle")
    return solve_reach_avoid(dyn, grid, r, c, horizon=problem.reach_horizon(1), **common)


def selected_names(problem: Problem, names: Sequence[str], reach_avoid: bool = False) -> list[str]:
    """``names`` checked against the problem, with ``reach_avoid`` appended when asked, in solve order (a
    chained value after the values it is chained to, which are added: :func:`neural_ras.chaining.solve_order`);
    a ValueError names an unknown one, or a reach-avoid value of a problem without an obstacle, before
    anything is solved."""
    chosen = list(names)
    for name in chosen:
        problem.check_value_name(name, allow_reach_avoid=True)
    if reach_avoid and "reach_avoid" not in chosen:
        chosen.append("reach_avoid")
    if "reach_avoid" in chosen:
        try:
            _obstacle_of_reach_avoid(problem)
        except ValueError as err:
            raise ValueError(f"reach_avoid=true: {err}") from None
    return solve_order(problem, chosen)


def compute_problem_values(
    problem: Problem,
    settings: SolverSettings,
    *,
    names: Sequence[str] | None = None,
    reach_avoid: bool = False,
    progress: bool = False,
    runtime: Runtime = DEFAULT_RUNTIME,
) -> dict[str, GridValueFunction]:
    """The values ``names`` (default: every value paper mode's Algorithm 1 reads; a mode's ``value_names()``
    for another) and the values they are chained to, in solve order (:func:`selected_names`; ``reach_avoid``
    last if asked)."""
    out: dict[str, GridValueFunction] = {}
    chosen = PaperMode(problem).value_names() if names is None else names
    for name in selected_names(problem, chosen, reach_avoid):
        out[name] = solve_value(problem, name, settings, progress, dependencies=out, runtime=runtime)
    return out


def check_grid_value(
    problem: Problem, name: str, vf: GridValueFunction, solver: SolverSettings | None, ignore: Sequence[str] = ()
) -> None:
    """A ValueError unless the loaded value ``vf`` has the fingerprint :func:`value_fingerprint` gives
    for ``name`` of ``problem`` with ``solver`` (None: the solver's part is not compared; ``ignore``: fields
    not compared at any level, e.g. ``grid`` for a value read at another grid's nodes). The message
    names the file, the differing fields and the command that re-solves the value."""
    where = vf.path if vf.path is not None else f"value {name}"
    folder = vf.path.parent if vf.path is not None else "<grid_dir>"
    resolve = (
        f"re-solve it with `neural-ras-grid problem={problem.name} values=[{name}] output_dir={folder}` and this "
        "run's problem.*, grid.* and solver.* overrides (or delete the file to have it solved here)"
    )
    stored = vf.meta.get("fingerprint")
    if not isinstance(stored, Mapping):
        raise ValueError(f"{where} has no fingerprint of what it was solved from (written before fingerprints were "
                         f"stored, or not by neural-ras-grid); {resolve}")
    differences = fingerprint_differences(stored, value_fingerprint(problem, name, solver), ignore=ignore)
    if differences:
        raise ValueError(f"{where} was solved from other inputs than {problem.name}'s {name} now: "
                         + "; ".join(differences) + f"; {resolve}")


def load_grid_values(
    problem: Problem,
    grid_dir: str | Path,
    names: Sequence[str],
    solver: SolverSettings | None = None,
    runtime: Runtime = DEFAULT_RUNTIME,
    storage: ValueStorage = DEFAULT_STORAGE,
) -> dict[str, GridValueFunction]:
    """Load ``<grid_dir>/<name>.npz`` for every value of ``names`` (e.g. a mode's ``value_names()``), each
    checked by its fingerprint (:func:`check_grid_value`); missing ones are solved with ``solver`` (chained
    ones from the values they are chained to, loaded or solved first) and saved there (a ValueError if
    ``solver`` is None). Every file is checked, and ``grid_dir`` checked writable, before the first solve.
    The values returned are kept as ``storage`` says (a solved one is saved as solved, then kept so)."""
    grid_dir = Path(grid_dir)
    wanted = list(names)
    names = solve_order(problem, wanted)
    out: dict[str, GridValueFunction] = {}
    missing = []
    for name in names:
        path = grid_dir / f"{name}.npz"
        if not path.is_file():
            missing.append(name)
            continue
        vf = GridValueFunction.load(path, runtime=runtime, storage=storage)
        check_grid_value(problem, name, vf, solver)
        out[name] = vf
    if missing and solver is None:
        raise ValueError(f"value files {[str(grid_dir / f'{n}.npz') for n in missing]} are missing and no solver "
                         "settings were given")
    if missing:
        check_writable(grid_dir, "grid_dir")
    for name in missing:
        log.info("%s missing: solving it", grid_dir / f"{name}.npz")
        vf = solve_value(problem, name, solver, dependencies=out, runtime=runtime)
        vf.save(grid_dir / f"{name}.npz")
        out[name] = vf
    return {name: _kept(out[name], storage) for name in wanted}


def _kept(vf: GridValueFunction, storage: ValueStorage) -> GridValueFunction:
    """``vf`` kept as ``storage`` says (itself when it already is)."""
    if vf.storage == storage:
        return vf
    kept = GridValueFunction(vf.grid, vf.values, vf.times, vf.kind, vf.meta, vf.dtype, vf.device, storage=storage)
    kept.path = vf.path
    return kept
