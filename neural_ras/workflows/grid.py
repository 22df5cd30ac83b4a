"""``neural-ras-grid``'s recipe: solve a problem's grid value functions and write them with a figure
each and a summary (:func:`run_grid`).

Writes ``<output_dir>/<name>.npz`` for each value asked (``values``; default the values of ``value_set``:
the paper's ``reach_1 .. reach_q1``, ``avoid_1 .. avoid_q2``, ``avoid_forever``, ``rclvf``, robust mode's
``chain_1 .. chain_q1``, ``finish``, ``avoid_j``, ``rclvf``; a chained value brings the values it is
chained to; ``reach_avoid=true`` adds the classic reach-avoid value), a figure ``<name>.png`` of each
zero level set over the targets and obstacles, and ``summary.json`` (one row per value:
:data:`SUMMARY_KEYS`, compile and step seconds apart, and their totals). A value brought in only as
a dependency is read from ``<output_dir>/<name>.npz`` when that file was solved with the same problem
and settings (``reused`` in its row), else solved and written.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path

from omegaconf import DictConfig

from neural_ras.configs import to_plain
from neural_ras.grid.settings import SolverSettings
from neural_ras.grid.value_function import GridValueFunction
from neural_ras.ground_truth import check_grid_value, selected_names, solve_value
from neural_ras.io import check_writable, write_json_atomic
from neural_ras.problem import Problem
from neural_ras.propagation.modes import value_names_of
from neural_ras.run_folder import output_lock
from neural_ras.runtime import DEFAULT_RUNTIME, Runtime
from neural_ras.workflows.budgets import check_grid_budget
from neural_ras.workflows.common import RunOutputs, grid_overrides, instantiate_settings

log = logging.getLogger("neural_ras.grid")
SUMMARY_KEYS = ("kind", "seconds", "compile_seconds", "step_seconds", "pack_seconds", "compiled", "threads",
                "converged")
"""The ``meta`` entries of each value that ``summary.json`` repeats (``seconds``: compile, steps and packing)."""
VALUE_SETS: dict[str, tuple[str, ...]] = {"auto": ("auto",), "robust": ("robust",), "paper": ("paper",),
                                           "both": ("robust", "paper")}
"""``value_set`` -> the modes whose values it holds: ``auto`` those ``neural-ras-ras`` reads by default
(robust mode's for a problem with a disturbance input, the paper's otherwise), ``both`` every one."""


def value_set_names(problem: Problem, value_set: str) -> list[str]:
    """The values of a value set (:data:`VALUE_SETS`)."""
    if value_set not in VALUE_SETS:
        raise ValueError(f"value_set={value_set!r} is not a value set; expected one of {list(VALUE_SETS)}")
    return value_names_of(problem, VALUE_SETS[value_set])


def reusable(
    problem: Problem, name: str, path: Path, settings: SolverSettings, runtime: Runtime
) -> GridValueFunction | None:
    """The value file ``path`` when it holds ``name`` of ``problem`` solved with ``settings`` (its fingerprint,
    :func:`~neural_ras.ground_truth.check_grid_value`), else None: a value that was not asked for but that
    an asked one is chained to is read from a valid file rather than solved again."""
    if not path.is_file():
        return None
    try:
        vf = GridValueFunction.load(path, runtime=runtime)
        check_grid_value(problem, name, vf, settings)
    except ValueError:
        return None
    log.info("%s: %s holds it (solved with these settings), not solved again", name, path)
    return vf


def _requested(cfg: DictConfig, problem: Problem) -> list[str]:
    """The value names ``cfg.values`` asks (null: those of ``cfg.value_set``); an empty or malformed list is
    refused."""
    requested = to_plain(cfg["values"])
    if requested is not None and not (isinstance(requested, list) and all(isinstance(n, str) for n in requested)):
        raise ValueError(f"values must be a list of value names such as [reach_1] or null, got {requested!r}")
    if requested == []:
        raise ValueError("values=[] names no value to solve; name some (values=[reach_1]) or leave values null "
                         "for those of value_set")
    return value_set_names(problem, str(cfg.value_set)) if requested is None else requested


@dataclass(frozen=True)
class GridPlan:
    """A grid run's checked inputs: the problem, solver settings, the values in solve order and those asked."""

    problem: Problem
    settings: SolverSettings
    names: list[str]
    asked: set[str]


def plan_grid(cfg: DictConfig, runtime: Runtime = DEFAULT_RUNTIME) -> GridPlan:
    """Every input of a grid run checked, nothing solved or written: the problem, value names, grid overrides,
    solver settings and the memory the values need against ``runtime.memory_limit``."""
    problem = Problem.from_config(cfg.problem, grid_overrides(cfg.grid, "grid"))
    settings = instantiate_settings(cfg.solver, "solver")
    requested = _requested(cfg, problem)
    names = selected_names(problem, requested, bool(cfg.reach_avoid))
    asked = set(requested) | ({"reach_avoid"} if cfg.reach_avoid else set())
    check_grid_budget(problem, names, runtime.memory_limit)
    return GridPlan(problem, settings, names, asked)


def run_grid(
    cfg: DictConfig, runtime: Runtime = DEFAULT_RUNTIME, outputs: RunOutputs | None = None
) -> dict[str, Path]:
    """Solve and save the values of ``cfg.problem`` named by ``cfg.values`` (null: those of ``cfg.value_set``)
    on ``runtime``; returns name -> npz path.

    All inputs are validated before the first solve starts (:func:`plan_grid`), then the output folder is
    checked and held (:func:`~neural_ras.run_folder.output_lock`) while the values are written; ``outputs``'
    files and log start then (:class:`~neural_ras.workflows.common.RunOutputs`).
    """
    plan = plan_grid(cfg, runtime)
    out = check_writable(cfg.output_dir, "output_dir")
    with output_lock(out, "neural-ras-grid"):
        (outputs or RunOutputs()).start(out)
        return _solve_all(cfg, plan.problem, plan.settings, plan.names, plan.asked, out, runtime)


def _solve_all(
    cfg: DictConfig, problem: Problem, settings: SolverSettings, names: list[str], asked: set[str], out: Path,
    runtime: Runtime,
) -> dict[str, Path]:
    """Solve (or reuse) every value of ``names`` into ``out``, with a figure each and ``summary.json``."""
    log.info("problem %s on grid %s: solving %s", problem.name, list(problem.grid.shape), names)
    paths: dict[str, Path] = {}
    solved: dict[str, GridValueFunction] = {}
    summary = []
    for name in names:
        path = out / f"{name}.npz"
        reused = None if name in asked else reusable(problem, name, path, settings, runtime)
        vf = reused if reused is not None else solve_value(problem, name, settings, progress=bool(cfg.progress),
                                                           dependencies=solved, runtime=runtime)
        if reused is None:
            vf.save(path)
        solved[name] = vf
        paths[name] = path
        row = {"name": name, "file": path.name, "reused": reused is not None,
               **{k: vf.meta.get(k) for k in SUMMARY_KEYS}}
        summary.append(row)
        log.info("%s: %s", name, json.dumps(row))
        if cfg.plot:
            from neural_ras.plotting.figures import save_figure
            from neural_ras.plotting.values import value_figure

            frame = vf.frame(vf.times[0].item())
            save_figure(value_figure(frame, vf.grid, problem, vf.kind, f"{problem.name}: {name}"), out / f"{name}.png")
    fresh = [row for row in summary if not row["reused"]]
    totals = {k: sum(row[k] or 0.0 for row in fresh) for k in ("compile_seconds", "step_seconds")}
    write_json_atomic(out / "summary.json", {"problem": problem.name, **totals, "values": summary})
    return paths
