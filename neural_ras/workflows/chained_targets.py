"""The target of a robust value a network is trained on (``chain_i``, ``finish``), from the value it is
chained to: a grid file or a trained run (:func:`chained_target`).

``value_settings.chained_to`` names a folder holding the dependency
(:func:`neural_ras.chaining.dependency`): ``<folder>/<dependency>.npz`` written by ``neural-ras-grid``
(its values solved on any grid; read at the problem grid's nodes) or ``<folder>/<dependency>/``, a
``neural-ras-train`` run. Either is checked as ``neural-ras-ras`` checks its values: the file's
fingerprint (:func:`neural_ras.ground_truth.check_grid_value`), or the run's problem, against what the
current problem gives for the dependency (its sets, windows, dynamics, chained values), in everything
but the grid. The target field is :func:`neural_ras.chaining.target_field`'s, the one the
grid solver chains with, so a chained network and the chained grid value solve the same problem.
"""

from __future__ import annotations

from pathlib import Path

from torch import Tensor

from neural_ras.chaining import dependency, target_field
from neural_ras.grid.settings import SolverSettings
from neural_ras.grid.value_function import GridValueFunction
from neural_ras.ground_truth import check_grid_value, fingerprint_differences, value_fingerprint
from neural_ras.neural.options import ValueSettings
from neural_ras.neural.runs import load_run
from neural_ras.problem import Problem
from neural_ras.value import ValueFunction

ANY_GRID = ("grid",)
"""What a dependency's fingerprint may differ in: its grid (it is read at the problem grid's nodes)."""


def chain_margin_cells(settings: ValueSettings) -> float:
    """``value_settings.chain_margin_cells`` (null: the grid solver's default)."""
    cells = settings.chain_margin_cells
    return SolverSettings().chain_margin_cells if cells is None else float(cells)


def dependency_value(problem: Problem, name: str, folder: str | Path) -> ValueFunction:
    """The value ``name`` is chained to, from ``folder`` (``<dependency>.npz`` or ``<dependency>/``); a
    ValueError names what was looked for, and a file of another value or problem is refused."""
    needed = dependency(problem, name)
    folder = Path(folder)
    grid_file, run_dir = folder / f"{needed}.npz", folder / str(needed)
    if grid_file.is_file():
        value = GridValueFunction.load(grid_file)
        found = (value.meta.get("name", needed), value.meta.get("problem", problem.name))
        if found != (needed, problem.name):
            raise ValueError(f"{grid_file} holds value {found[0]!r} of problem {found[1]!r}; {name} is chained to "
                             f"{needed!r} of {problem.name!r}")
        check_grid_value(problem, str(needed), value, None, ignore=ANY_GRID)
        return value
    if (run_dir / "config.yaml").is_file():
        cfg, value = load_run(run_dir)
        if str(cfg.value) != str(needed):
            raise ValueError(f"{run_dir} holds value {cfg.value!r}; {name} is chained to {needed!r}")
        trained = Problem.from_config(cfg.problem)
        differences = fingerprint_differences(value_fingerprint(trained, needed, None),
                                              value_fingerprint(problem, needed, None), ignore=ANY_GRID)
        if differences:
            raise ValueError(f"{run_dir} was trained on other inputs than {problem.name}'s {needed} now: "
                             + "; ".join(d.replace(": file ", ": run ") for d in differences)
                             + f"; train it again with this run's problem.* overrides (value={needed})")
        return value
    raise ValueError(f"{name} is chained to {needed!r}: value_settings.chained_to={str(folder)!r} holds neither "
                     f"{grid_file.name} (neural-ras-grid problem={problem.name} values=[{needed}]) nor a run "
                     f"{run_dir.name}/ (neural-ras-train value={needed})")


def chained_target(
    problem: Problem, name: str, settings: ValueSettings
) -> tuple[Tensor, float | None] | None:
    """``(field (*problem.grid.shape), l* or None)`` of robust value ``name`` from
    ``settings.chained_to`` (:class:`~neural_ras.neural.module.ValueFunctionModule`'s
    ``target_field``); None for the paper's values. A ValueError when ``chained_to`` is missing."""
    if not problem.check_value_name(name).chained:
        return None
    folder = settings.chained_to
    if not folder:
        raise ValueError(f"{name} is a chained value: set value_settings.chained_to=<folder> holding the value it is "
                         f"chained to, {dependency(problem, name)!r} (a neural-ras-grid output_dir or a runs folder)")
    target = target_field(problem, name, dependency_value(problem, name, folder), chain_margin_cells(settings))
    return target.values, target.im_level
