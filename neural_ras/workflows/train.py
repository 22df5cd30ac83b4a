"""``neural-ras-train``'s recipe: train SIREN value functions on their HJI-VI residuals (:func:`train`).

A run folder holds the resolved ``config.yaml``, ``checkpoints/{last,best}.ckpt``, CSV and
TensorBoard logs, ``metrics.json`` (final metrics against the grid reference) and ``figures/``;
:func:`neural_ras.neural.runs.load_value_function` rebuilds the value function from the folder
alone. :func:`train_runs` trains several values of a problem into a runs folder (one run per value
name), the layout ``neural-ras-ras source=neural`` reads.

Everything that can be checked is checked before the first step: every value's settings (``value=paper``
included), every value's validation reference, the writability of every run folder and, for a resume
(``ckpt_path``), the checkpoint and the run folder's ``config.yaml`` against the new config
(:func:`neural_ras.neural.checkpoints.check_resume`); a resume logs to a new CSV segment
(:mod:`neural_ras.neural.csv_history`), so the history before it stays.
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import math
import os
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import hydra
import lightning as L
import torch
from omegaconf import DictConfig, OmegaConf, open_dict

from neural_ras.configs import config_dir, section
from neural_ras.io import atomic_path, check_writable, write_json_atomic
from neural_ras.metrics import GridReference, VerificationReport, compare_on_reference
from neural_ras.neural.checkpoints import check_resume
from neural_ras.neural.csv_history import segment_version
from neural_ras.neural.module import ValueFunctionModule
from neural_ras.neural.options import ModelOptions, ValueSettings
from neural_ras.neural.sampler_options import SamplerOptions
from neural_ras.problem import Problem
from neural_ras.runtime import DEFAULT_RUNTIME, Runtime
from neural_ras.workflows.budgets import check_training_budget
from neural_ras.workflows.common import RunOutputs
from neural_ras.workflows.config_store import register
from neural_ras.workflows.references import (
    build_reference,
    value_settings_for,
    warm_start_value,
    with_own_im,
)
from neural_ras.workflows.train_checks import (
    VALUE_SETS,
    Target,
    chained_later,
    checked_config,
    validation_settings,
    value_module,
    value_target,
)

log = logging.getLogger("neural_ras.train")
@dataclass(frozen=True)
class TrainResult:
    """One trained value: its run folder, wall and CPU time of ``fit``, final metrics (None without a reference)."""

    name: str
    run_dir: Path
    wall_time_s: float
    cpu_time_s: float
    steps: int
    final_loss: float
    metrics: dict[str, float] | None


def _instantiate_group(group: DictConfig | None) -> list[Any]:
    return [hydra.utils.instantiate(node) for node in (group or {}).values() if node is not None]


def _is_rank_zero() -> bool:
    return os.environ.get("LOCAL_RANK", "0") == "0" and os.environ.get("NODE_RANK", "0") == "0"


def neural_figure(module: ValueFunctionModule, reference: GridReference | None) -> Any:
    """Neural level sets over the grid's at the first reference slice (a matplotlib figure)."""
    import matplotlib.pyplot as plt

    from neural_ras.plotting.neural import plot_neural_vs_grid

    grid = reference.grid if reference is not None else module.problem.grid
    t = reference.times[0] if reference is not None else (0.0 if module.spec.stationary else -module.spec.horizon)
    level = reference.level if reference is not None else 0.0
    states = grid.states(torch.float64).reshape(-1, grid.ndim)
    neural = torch.as_tensor(module.value_function().value(states, t)).reshape(grid.shape)
    fig, ax = plt.subplots(figsize=(5, 4.5))
    ref_values = None if reference is None else reference.values[0]
    title = f"{module.problem.name} {module.spec.name} t={t:g}"
    plot_neural_vs_grid(grid, neural, ref_values, level, ax=ax, title=title)
    return fig


def _prepared(
    cfg: DictConfig, name: str, run_dir: Path, runtime: Runtime
) -> tuple[DictConfig, GridReference | None]:
    """The run's own config (value, output folder and value settings resolved; no ``per_value``) and
    its validation reference (a solve on ``runtime``)."""
    cfg = cfg.copy()
    with open_dict(cfg):
        cfg.value = name
        cfg.output_dir = str(run_dir)
    reference, settings = build_reference(cfg.problem, name, value_settings_for(cfg, name), validation_settings(cfg),
                                          runtime)
    with open_dict(cfg):
        for key, value in dataclasses.asdict(settings).items():  # a schema node takes values key by key
            cfg.value_settings[key] = value
        cfg.per_value = {}
        if reference is None and str(validation_settings(cfg).monitor).startswith("val/"):
            cfg.validation.monitor = None
    return cfg, reference


def _loggers(cfg: DictConfig, resume_step: int | None) -> list[Any]:
    """The run's loggers; a resumed run's CSV loggers write a new segment (:func:`segment_version`)."""
    nodes = cfg.logger.copy() if cfg.logger else {}
    if resume_step is not None:
        with open_dict(nodes):
            for node in nodes.values():
                if node is not None and str(node.get("_target_", "")).endswith("CSVLogger"):
                    node.version = segment_version(Path(node.save_dir), resume_step, str(node.get("name", "csv")))
    return _instantiate_group(nodes)


def _trainer(cfg: DictConfig, reference: GridReference | None, resume_step: int | None) -> L.Trainer:
    """The Lightning trainer of a run: its callbacks (no best checkpoint without a monitor) and loggers."""
    callbacks_cfg = cfg.callbacks.copy()
    if validation_settings(cfg).monitor is None and "best" in callbacks_cfg:
        with open_dict(callbacks_cfg):
            del callbacks_cfg["best"]
    extra: dict[str, Any] = {} if reference is not None else {"limit_val_batches": 0}
    return hydra.utils.instantiate(
        cfg.trainer, callbacks=_instantiate_group(callbacks_cfg), logger=_loggers(cfg, resume_step), **extra
    )


def write_metrics(run_dir: Path, report: VerificationReport | None, extra: dict[str, Any]) -> None:
    """``metrics.json``: the final report (when there is a reference) and run facts."""
    write_json_atomic(run_dir / "metrics.json", {**extra, "verification": None if report is None else report.to_json()})


def train_value(
    cfg: DictConfig,
    name: str,
    run_dir: Path,
    reference: GridReference | None,
    target: Target = None,
    runtime: Runtime = DEFAULT_RUNTIME,
    started: Callable[[], None] | None = None,
) -> TrainResult:
    """Train value ``name`` into ``run_dir`` (resolved config, checkpoints, logs, metrics, figure) from its
    prepared config (:func:`_prepared`), reference and (a chained value) target; a resume is checked before
    anything is written, and ``started`` called then (the command line's config files and log). A warm
    start's coarse grid value is solved on ``runtime``."""
    L.seed_everything(int(cfg.seed), workers=True, verbose=False)
    settings = section(ValueSettings, "value_settings", cfg.value_settings)
    warm = warm_start_value(cfg, name, settings, runtime)
    module = value_module(cfg, name, settings, reference, target, warm_start=warm)
    resume_step = check_resume(cfg.ckpt_path, dict(module.hparams), module, run_dir) if cfg.ckpt_path else None
    run_dir.mkdir(parents=True, exist_ok=True)
    if started is not None:
        started()
    if _is_rank_zero():
        with atomic_path(run_dir / "config.yaml") as tmp:
            tmp.write_text(OmegaConf.to_yaml(cfg, resolve=True))
    trainer = _trainer(cfg, reference, resume_step)
    start, cpu_start = time.perf_counter(), time.process_time()
    trainer.fit(module, ckpt_path=cfg.ckpt_path, weights_only=True)
    wall, cpu = time.perf_counter() - start, time.process_time() - cpu_start
    trainer.save_checkpoint(run_dir / "checkpoints" / "last.ckpt", weights_only=False)  # all a resume needs
    final_loss = float(trainer.callback_metrics.get("train/loss", torch.tensor(math.nan)))
    report = None
    if reference is not None:
        value_function = module.value_function()
        report = with_own_im(module.problem, value_function, reference, compare_on_reference(value_function, reference))
    if _is_rank_zero():
        extra = {"value": name, "problem": module.problem.name, "wall_time_s": wall, "cpu_time_s": cpu,
                 "steps": trainer.global_step, "final_loss": final_loss}
        write_metrics(run_dir, report, extra)
        if cfg.plot:
            from neural_ras.plotting.figures import save_figure

            save_figure(neural_figure(module, reference), run_dir / "figures" / f"{name}.png", bbox_inches="tight")
    metrics = None if report is None else report.summary()
    if metrics is not None:
        log.info("%s: %s", name, ", ".join(f"{k}={v:.4g}" for k, v in metrics.items()))
        if report.own_im is not None:
            log.info("%s own I_M: %s", name, report.own_im.to_json())
    return TrainResult(name, run_dir, wall, cpu, trainer.global_step, final_loss, metrics)


def run_dir_of(cfg: DictConfig) -> Path:
    """The run folder: Hydra's run dir when Hydra runs (identical across DDP ranks), else ``output_dir``."""
    from hydra.core.hydra_config import HydraConfig

    if HydraConfig.initialized():
        return Path(HydraConfig.get().runtime.output_dir)
    return Path(cfg.output_dir)


def train(cfg: DictConfig, runtime: Runtime | None = None, outputs: RunOutputs | None = None) -> list[TrainResult]:
    """Train ``cfg.value`` (or every value of ``value=paper`` / ``value=robust``, one subfolder each; a
    ``value=robust`` run with ``value_settings.chained_to`` null chains each value to the run of its
    dependency trained before it in the same folder) on ``runtime`` (None: ``cfg.runtime`` as given, whose
    null threads leave torch's count; its ``memory_limit`` bounds a training batch). ``outputs``' files and log
    (:class:`~neural_ras.workflows.common.RunOutputs`) start in the run folder once every check has passed, a
    resume's included, so a refused run writes nothing."""
    runtime = runtime or section(Runtime, "runtime", cfg.runtime)
    names, targets = plan_train(cfg, runtime)
    with runtime.in_effect():
        return _train(cfg, names, targets, runtime, outputs or RunOutputs())


def plan_train(cfg: DictConfig, runtime: Runtime = DEFAULT_RUNTIME) -> tuple[list[str], dict[str, Target]]:
    """Every input of a training checked, nothing trained or written (:func:`~neural_ras.workflows.train_checks.
    checked_config`, and the batch's memory and the points against their bounds); the value names and targets."""
    names, targets = checked_config(cfg)
    model = section(ModelOptions, "model", cfg.model)
    check_training_budget(section(SamplerOptions, "sampler", cfg.sampler).batch_size, model.width, model.depth,
                          Problem.from_config(cfg.problem).dynamics.state_dim, int(cfg.trainer.max_steps),
                          runtime.memory_limit)
    return names, targets


def _train(
    cfg: DictConfig, names: list[str], targets: dict[str, Target], runtime: Runtime, outputs: RunOutputs
) -> list[TrainResult]:
    """:func:`train` after its checks, on ``runtime``'s threads."""
    root = run_dir_of(cfg)
    problem = Problem.from_config(cfg.problem)
    run_dirs = {name: root / name if cfg.value in VALUE_SETS else root for name in names}
    later = {name: chained_later(cfg, problem, name) for name in names}
    if any(later.values()):
        cfg = cfg.copy()
        with open_dict(cfg):
            cfg.value_settings.chained_to = str(root)
    prepared = {name: _prepared(cfg, name, run_dirs[name], runtime) for name in names}  # references first
    for name, (run_cfg, _) in prepared.items():  # the settings the references completed (the R-CLVF cap vs a)
        settings = section(ValueSettings, "value_settings", run_cfg.value_settings)
        value_module(run_cfg, name, settings, None, targets[name])
    for run_dir in run_dirs.values():
        check_writable(run_dir, "output_dir")
    results = []
    for name in names:  # a target built later comes from the run of its dependency, trained just before
        run_cfg, reference = prepared[name]
        settings = section(ValueSettings, "value_settings", run_cfg.value_settings)
        target = value_target(problem, name, settings) if later[name] else targets[name]
        started = functools.partial(outputs.start, root) if _is_rank_zero() else None
        results.append(train_value(run_cfg, name, run_dirs[name], reference, target, runtime, started))
    return results


def experiment_name(problem_name: str, value: str) -> str | None:
    """``<problem>_<value>`` when ``conf/experiment`` ships a config of that name, else None."""
    name = f"{problem_name}_{value}"
    return name if (config_dir() / "experiment" / f"{name}.yaml").is_file() else None


def train_runs(
    problem_name: str,
    runs_dir: str | Path,
    names: Sequence[str],
    overrides: Sequence[str] = (),
    per_value: Mapping[str, Sequence[str]] | None = None,
) -> dict[str, Path]:
    """Train ``names`` of a problem into ``<runs_dir>/<name>`` (the layout
    :func:`neural_ras.neural.runs.load_neural_values` reads).

    Each value uses its shipped experiment config (``experiment=<problem>_<name>``) when there is
    one, else ``problem=<problem> value=<name>``, then ``overrides`` and ``per_value[name]`` (Hydra
    override strings, e.g. ``trainer.max_steps=200``). Returns name -> run folder.
    """
    from hydra import compose, initialize_config_dir

    register()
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
