"""The neural form of ``neural-ras-ras``: trained networks drive Algorithm 1, the grid certifies.

    neural-ras-train problem=paper_di1 value=all output_dir=runs/paper_di1     # one subfolder per value
    neural-ras-ras problem=paper_di1 values=neural runs=runs/paper_di1

``runs`` is a folder holding one ``neural-ras-train`` run per value name, ``<runs>/<name>/`` with
its ``config.yaml`` and ``checkpoints/`` -- exactly what ``neural-ras-train value=all`` writes (or
single-value runs moved or linked there under their value names). The grid values (the ground
truth) come from ``grid_dir`` as for ``values=grid`` (solved and saved there when missing).

:func:`certified_run` runs :func:`neural_ras.certification.certify` (neural ACSs, every state
cross-checked against the grid values) and, with ``compare_grid``, the grid-only Algorithm 1 on the
same candidates for the overlap figures.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from torch import Tensor

from neural_ras.certification import CertificationSettings, CertifiedRAS, certify
from neural_ras.grid.value_function import GridValueFunction
from neural_ras.neural.value_function import NeuralValueFunction
from neural_ras.problem import Problem
from neural_ras.propagation import PropagationSettings, RASResult, propagate
from neural_ras.run_verification import RunInputError, load_run


def load_neural_values(
    problem: Problem, runs_dir: str | Path | None, which: str = "best", device: str = "cpu"
) -> dict[str, NeuralValueFunction]:
    """``<runs_dir>/<name>`` for every ``problem.value_names()``, each checked to be that value of
    that problem (:class:`RunInputError` naming the folder otherwise)."""
    if runs_dir is None:
        raise RunInputError("values=neural needs runs=<folder> holding one neural-ras-train run per value name")
    runs_dir = Path(runs_dir)
    if not runs_dir.is_dir():
        raise RunInputError(f"runs folder {runs_dir} does not exist (expected <runs>/<value name>/ training runs)")
    missing = [name for name in problem.value_names() if not (runs_dir / name).is_dir()]
    if missing:
        found = sorted(p.name for p in runs_dir.iterdir() if p.is_dir())
        raise RunInputError(
            f"{runs_dir} lacks runs {missing} (found {found}); train them with "
            f"neural-ras-train problem={problem.name} value=all output_dir={runs_dir}"
        )
    out: dict[str, NeuralValueFunction] = {}
    for name in problem.value_names():
        cfg, vf = load_run(runs_dir / name, which, device)
        if str(cfg.value) != name or str(cfg.problem.name) != problem.name:
            raise RunInputError(
                f"{runs_dir / name} holds value {cfg.value!r} of problem {cfg.problem.name!r}, "
                f"expected {name!r} of {problem.name!r}"
            )
        cap = vf.meta.get("divergence_cap", math.inf)
        if vf.kind == "rclvf" and cap is None:
            raise RunInputError(
                f"{runs_dir / name}: the R-CLVF was trained without value_settings.divergence_cap; "
                "Algorithm 1 needs it to tell D_gamma apart (retrain with a cap)"
            )
        out[name] = vf
    return out


def certified_run(
    problem: Problem,
    neural_values: Mapping[str, NeuralValueFunction],
    grid_values: Mapping[str, GridValueFunction],
    states: Tensor,
    settings: PropagationSettings,
    certification: CertificationSettings | None = None,
    compare_grid: bool = True,
    track: Mapping[str, Sequence[float] | Tensor] | None = None,
) -> CertifiedRAS:
    """:func:`certify` on ``states`` (``(N, n)``), with the grid-only run for the overlap when ``compare_grid``."""
    grid_result = propagate(problem, grid_values, states, settings) if compare_grid else None
    return certify(problem, neural_values, grid_values, states, settings, certification, grid_result, track=track)


def certified_from_config(
    cfg: Mapping[str, Any],
    problem: Problem,
    neural_values: Mapping[str, NeuralValueFunction],
    grid_values: Mapping[str, GridValueFunction],
    states: Tensor,
    settings: PropagationSettings,
    track: Mapping[str, Sequence[float] | Tensor] | None = None,
) -> tuple[RASResult, dict[str, Any]]:
    """``neural-ras-ras values=neural``: the certified run as configured (``cfg.certification``,
    ``cfg.compare_grid``); returns the certified :class:`RASResult` and the report's extra fields
    (``certification``: :class:`CertificationReport` as JSON)."""
    certification = CertificationSettings.from_config(dict(cfg["certification"]))
    out = certified_run(
        problem, neural_values, grid_values, states, settings, certification, bool(cfg["compare_grid"]), track
    )
    return out.result, {"values": "neural", "runs": str(cfg["runs"]), "certification": out.report.to_json()}


def experiment_name(problem_name: str, value: str) -> str | None:
    """``<problem>_<value>`` when ``conf/experiment`` ships a config of that name, else None."""
    from neural_ras.problem import config_dir

    name = f"{problem_name}_{value}"
    return name if (config_dir() / "experiment" / f"{name}.yaml").is_file() else None


def train_runs(
    problem_name: str,
    runs_dir: str | Path,
    names: Sequence[str],
    overrides: Sequence[str] = (),
    per_value: Mapping[str, Sequence[str]] | None = None,
) -> dict[str, Path]:
    """Train ``names`` of a problem into ``<runs_dir>/<name>`` (the layout :func:`load_neural_values` reads).

    Each value uses its shipped experiment config (``experiment=<problem>_<name>``) when there is
    one, else ``problem=<problem> value=<name>``, then ``overrides`` and ``per_value[name]`` (Hydra
    override strings, e.g. ``trainer.max_steps=200``). Returns name -> run folder.
    """
    from hydra import compose, initialize_config_dir

    from neural_ras.cli.train import train
    from neural_ras.problem import config_dir

    runs_dir = Path(runs_dir)
    out: dict[str, Path] = {}
    for name in names:
        experiment = experiment_name(problem_name, name)
        base = [f"experiment={experiment}"] if experiment else [f"problem={problem_name}", f"value={name}"]
        args = [*base, f"output_dir={runs_dir / name}", *overrides, *((per_value or {}).get(name, ()))]
        with initialize_config_dir(config_dir=str(config_dir()), version_base="1.3"):
            cfg = compose("train", overrides=args)
        train(cfg)
        out[name] = runs_dir / name
    return out
