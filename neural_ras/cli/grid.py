"""``neural-ras-grid``: compute every grid value function a problem's Algorithm 1 needs.

    neural-ras-grid problem=paper_di1
    neural-ras-grid problem=paper_dubins grid.shape=[51,51,31] solver.accuracy=high output_dir=/tmp/dubins
    neural-ras-grid problem=paper_di1 reach_avoid=true      # also the classic reach-avoid value

Writes ``<output_dir>/<name>.npz`` for each of ``reach_1 .. reach_q1``, ``avoid_1 .. avoid_q2``,
``avoid_forever``, ``rclvf`` (and ``reach_avoid`` when asked), a figure ``<name>.png`` of each zero
level set over the targets and obstacles, and ``summary.json`` (one row per value).
"""

from __future__ import annotations

import json
import logging
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import hydra
from omegaconf import DictConfig, OmegaConf

from neural_ras.grid.solver import SolverSettings, solve_value
from neural_ras.io import write_json_atomic
from neural_ras.problem import Problem, config_dir

log = logging.getLogger("neural_ras.grid")


def grid_overrides(cfg: Mapping[str, Any] | None) -> dict[str, Any]:
    """The non-null entries of a ``grid:`` override block (``lo``, ``hi``, ``shape``)."""
    return {k: list(v) for k, v in (cfg or {}).items() if v is not None}


def run_grid(cfg: DictConfig) -> dict[str, Path]:
    """Solve and save every value of ``cfg.problem``; returns name -> npz path.

    All inputs (problem, grid overrides, solver settings, output folder) are validated before the
    first solve starts.
    """
    problem = Problem.from_config(cfg.problem, grid_overrides(OmegaConf.to_container(cfg.grid)))
    settings = SolverSettings.from_config(OmegaConf.to_container(cfg.solver))
    out = Path(cfg.output_dir)
    out.mkdir(parents=True, exist_ok=True)
    names = problem.value_names() + (["reach_avoid"] if cfg.reach_avoid else [])
    log.info("problem %s on grid %s: solving %s", problem.name, list(problem.grid.shape), names)
    paths: dict[str, Path] = {}
    summary = []
    for name in names:
        vf = solve_value(problem, name, settings, progress=bool(cfg.progress))
        path = out / f"{name}.npz"
        vf.save(path)
        paths[name] = path
        row = {"name": name, "file": path.name, **{k: vf.meta.get(k) for k in ("kind", "seconds", "converged")}}
        summary.append(row)
        log.info("%s: %s", name, json.dumps(row))
        if cfg.plot:
            from neural_ras.plotting.values import save_figure, value_figure

            frame = vf.frame(vf.times[0].item())
            save_figure(value_figure(frame, vf.grid, problem, vf.kind, f"{problem.name}: {name}"), out / f"{name}.png")
    write_json_atomic(out / "summary.json", {"problem": problem.name, "values": summary})
    return paths


@hydra.main(version_base="1.3", config_path=str(config_dir()), config_name="grid")
def main(cfg: DictConfig) -> None:
    """Console entry point."""
    run_grid(cfg)


if __name__ == "__main__":
    main()
