"""``neural-ras-ras``: Algorithm 1 on a problem's candidates; writes the RAS set, a report and a figure.

    neural-ras-ras problem=paper_di1
    neural-ras-ras problem=paper_dubins ras.sampling=value_optimal
    neural-ras-ras problem=paper_di3 robustness.seeds=5

Reads the grid value functions ``<grid_dir>/<name>.npz`` written by ``neural-ras-grid`` (computing
and saving the missing ones with ``solver``), runs :func:`neural_ras.propagation.propagate` on the
candidates (default ``problem.candidate_grid()``) and writes, each through a temporary file:

* ``ras.npz``: ``states (N, n)``, ``accepted (N,)`` bool, ``reason (N,)`` int, ``reason_names``,
  ``removal_time (N,)``, ``candidate_shape``;
* ``report.json``: candidates, accepted, accepted_area (count x candidate cell volume), iterations,
  propagation_seconds, reasons (name -> count), settings, trajectories (outcome and reason of
  each named state, next to the paper's expectation), and the robustness re-runs when asked;
* ``ras.png``: the paper-style figure.

``values=neural runs=<dir>``: the networks of ``<dir>/<name>/`` drive Algorithm 1, every state is
cross-checked against the grid values, report.json gains ``certification`` and ``neural_margin``
(:mod:`neural_ras.neural_ras_run`); the robustness re-runs use the neural runs' settings.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import hydra
import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf

from neural_ras.cli.grid import grid_overrides
from neural_ras.grid.grid import Grid
from neural_ras.grid.solver import SolverSettings, solve_value
from neural_ras.grid.value_function import GridValueFunction
from neural_ras.io import atomic_path, save_npz_atomic, write_json_atomic
from neural_ras.problem import Problem, config_dir
from neural_ras.propagation import PropagationSettings, RASResult, Reason, propagate
from neural_ras.value import ValueFunction

log = logging.getLogger("neural_ras.ras")
VALUE_SOURCES = ("grid", "neural")


def load_grid_values(
    problem: Problem, grid_dir: Path, solver: SolverSettings | None = None
) -> dict[str, GridValueFunction]:
    """Load ``<grid_dir>/<name>.npz`` for every ``problem.value_names()``; missing ones are solved
    with ``solver`` and saved there (a ValueError if ``solver`` is None). Grids must match the problem's."""
    out: dict[str, GridValueFunction] = {}
    for name in problem.value_names():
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
            vf = solve_value(problem, name, solver)
            vf.save(path)
        out[name] = vf
    return out


def candidate_grid(problem: Problem, overrides: dict[str, Any]) -> Grid:
    """``problem.candidate_grid()`` with non-null ``lo``/``hi``/``shape`` overrides."""
    base = problem.candidate_grid()
    spec = {"lo": base.lo, "hi": base.hi, "shape": base.shape, **overrides}
    return Grid(tuple(spec["lo"]), tuple(spec["hi"]), tuple(spec["shape"]), base.periodic_dims)


def ras_report(problem: Problem, result: RASResult, candidates: Grid) -> dict[str, Any]:
    """The JSON report of a run (see the module docstring)."""
    report = result.to_json()
    report["problem"] = problem.name
    report["accepted_area"] = int(result.accepted.sum()) * candidates.cell_volume
    report["candidate_grid"] = {"lo": list(candidates.lo), "hi": list(candidates.hi), "shape": list(candidates.shape)}
    expected = {ns.name: ns.expected for ns in problem.named_states}
    for name, row in report["trajectories"].items():
        row["paper_expected"] = expected.get(name)
    return report


def run_ras(cfg: DictConfig) -> dict[str, Any]:
    """Run Algorithm 1 as configured; returns the report (also written to ``output_dir``)."""
    source = cfg["values"]
    if source not in VALUE_SOURCES:
        raise ValueError(f"values={source!r} is not available; expected one of {list(VALUE_SOURCES)}")
    problem = Problem.from_config(cfg.problem, grid_overrides(OmegaConf.to_container(cfg.grid)))
    settings = PropagationSettings.from_config(OmegaConf.to_container(cfg.ras))
    solver = SolverSettings.from_config(OmegaConf.to_container(cfg.solver))
    candidates = candidate_grid(problem, grid_overrides(OmegaConf.to_container(cfg.candidates)))
    if source == "neural":
        from neural_ras.neural_ras_run import (
            certified_from_config,
            certified_robustness_from_config,
            load_neural_values,
        )

        neural = load_neural_values(problem, cfg.runs, cfg.checkpoint)
    out = Path(cfg.output_dir)
    out.mkdir(parents=True, exist_ok=True)
    values: dict[str, ValueFunction] = dict(load_grid_values(problem, Path(cfg.grid_dir), solver))
    states = candidates.states(dtype=torch.float64).reshape(-1, problem.dynamics.state_dim)
    log.info("%s: Algorithm 1 on %d candidates", problem.name, states.shape[0])
    track = {ns.name: ns.state for ns in problem.named_states}
    if source == "neural":
        grid_values, values = values, dict(neural)
        result, extra = certified_from_config(cfg, problem, values, grid_values, states, settings, track)
    else:
        result, extra = propagate(problem, values, states, settings, track=track), {}
    report = {**ras_report(problem, result, candidates), **extra}
    if int(cfg.robustness.seeds) > 0 and source == "neural":
        accepted = states[result.accepted]
        rob = certified_robustness_from_config(cfg, problem, values, grid_values, accepted, result.settings)
        report["robustness"] = rob.to_json()
    elif int(cfg.robustness.seeds) > 0:
        from neural_ras.robustness import check_robustness

        rob = check_robustness(
            problem,
            values,
            states[result.accepted],
            result.settings,
            range(int(cfg.robustness.seeds)),
            list(cfg.robustness.policies),
            im_level=result.im_level,
        )
        report["robustness"] = rob.to_json()
    save_npz_atomic(
        out / "ras.npz",
        states=states.numpy(),
        accepted=result.accepted.numpy(),
        reason=result.reasons.numpy(),
        reason_names=np.array([r.name for r in Reason]),
        removal_time=result.removal_times.numpy(),
        candidate_shape=np.array(candidates.shape),
    )
    write_json_atomic(out / "report.json", report)
    if cfg.plot:
        from neural_ras.plotting.ras import ras_figure
        from neural_ras.plotting.values import save_figure

        with atomic_path(out / "ras.png") as tmp:
            save_figure(ras_figure(problem, result, candidates, values), tmp)
    log.info(
        "%s: %d of %d accepted in %d iterations (%.2f s)",
        problem.name,
        report["accepted"],
        report["candidates"],
        report["iterations"],
        report["propagation_seconds"],
    )
    return report


@hydra.main(version_base="1.3", config_path=str(config_dir()), config_name="ras")
def main(cfg: DictConfig) -> None:
    """Console entry point."""
    run_ras(cfg)


if __name__ == "__main__":
    main()
