"""``neural-ras-train``: train SIREN value functions on HJI-VI residuals (Lightning + Hydra).

    neural-ras-train problem=paper_di1 value=reach_1
    neural-ras-train experiment=paper_di1_reach_1
    neural-ras-train problem=paper_di1 value=all               # every value Algorithm 1 needs
    neural-ras-train ... ckpt_path=<run>/checkpoints/last.ckpt  # resume exactly where it stopped
    neural-ras-train ... trainer=ddp trainer.devices=4          # each rank samples its own points

A run folder holds the resolved ``config.yaml``, ``checkpoints/{last,best}.ckpt``, CSV and
TensorBoard logs, ``metrics.json`` (final metrics against the grid reference) and ``figures/``.
:func:`neural_ras.neural.load_value_function` rebuilds the value function from the folder alone.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import os
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import hydra
import lightning as L
import torch
from lightning.pytorch.callbacks import Callback
from omegaconf import DictConfig, OmegaConf, open_dict

from neural_ras.io import atomic_path
from neural_ras.neural.module import ValueFunctionModule
from neural_ras.neural.residuals import value_spec
from neural_ras.problem import Problem, config_dir
from neural_ras.propagation import compute_im_level
from neural_ras.verification import (
    GridReference,
    VerificationReport,
    compare_on_reference,
    reference_from_value_function,
    slice_times,
)

log = logging.getLogger(__name__)


class TrainingDiverged(RuntimeError):
    """The loss became NaN/inf or grew past ``max_ratio`` times its best value."""


class DivergenceGuard(Callback):
    """Stops training with :class:`TrainingDiverged` on a non-finite or diverging loss.

    The exception leaves the checkpoints untouched, so ``last.ckpt`` is the last good state.

    Args:
        max_ratio: a loss above ``max_ratio * best loss so far`` (after warm-up) counts as diverged.
        warmup_steps: steps before the ratio test starts (non-finite losses stop at once).
    """

    def __init__(self, max_ratio: float = 1e4, warmup_steps: int = 50) -> None:
        if not max_ratio > 1:
            raise ValueError(f"max_ratio must be > 1, got {max_ratio}")
        self.max_ratio = float(max_ratio)
        self.warmup_steps = int(warmup_steps)
        self.best = math.inf

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        loss = float(outputs["loss"] if isinstance(outputs, Mapping) else outputs)
        step = trainer.global_step
        where = f"at step {step}; the run stopped and kept its last good checkpoint in {trainer.default_root_dir}"
        if not math.isfinite(loss):
            raise TrainingDiverged(f"loss is {loss} {where} (lower optim.lr or check the problem)")
        if step > self.warmup_steps and loss > self.max_ratio * self.best:
            raise TrainingDiverged(f"loss {loss:.3g} exceeds {self.max_ratio:g} x its best {self.best:.3g} {where}")
        if step >= self.warmup_steps:
            self.best = min(self.best, loss)

    def state_dict(self) -> dict[str, float]:
        return {"best": self.best}

    def load_state_dict(self, state_dict: dict[str, float]) -> None:
        self.best = float(state_dict["best"])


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


def _plain(node: Any) -> Any:
    return OmegaConf.to_container(node, resolve=True) if isinstance(node, DictConfig) else node


def value_settings_for(cfg: DictConfig, name: str) -> dict[str, Any]:
    """``value_settings`` merged with ``per_value[name]``."""
    settings = dict(_plain(cfg.value_settings) or {})
    override = _plain(cfg.get("per_value") or {}).get(name) or {}
    unknown = sorted(set(override) - set(settings))
    if unknown:
        raise ValueError(f"per_value.{name} has unknown keys {unknown}; expected some of {sorted(settings)}")
    settings.update(override)
    return settings


def check_config(cfg: DictConfig) -> list[str]:
    """Validate the top-level choices before any long work; return the value names to train."""
    problem = Problem.from_config(cfg.problem)
    names = problem.value_names()
    if cfg.value == "all":
        if cfg.get("ckpt_path"):
            raise ValueError("ckpt_path resumes one value: set value=<name>, not value=all")
        selected = names
    elif cfg.value in names:
        selected = [str(cfg.value)]
    else:
        raise ValueError(f"unknown value {cfg.value!r} for problem {problem.name!r}; expected one of {names} or 'all'")
    if cfg.validation.reference not in ("none", "solve", "file"):
        raise ValueError(f"validation.reference must be none, solve or file, got {cfg.validation.reference!r}")
    if cfg.validation.reference == "file" and not cfg.validation.path:
        raise ValueError("validation.reference=file needs validation.path (a GridValueFunction npz)")
    if cfg.ckpt_path and not Path(cfg.ckpt_path).is_file():
        raise FileNotFoundError(f"ckpt_path {cfg.ckpt_path} does not exist")
    max_steps = int(cfg.trainer.max_steps)
    if max_steps < 1:
        raise ValueError(f"trainer.max_steps must be >= 1, got {max_steps}")
    for name in selected:
        settings = value_settings_for(cfg, name)
        if settings.get("horizon") is not None and not settings["horizon"] > 0:
            raise ValueError(f"value_settings.horizon for {name} must be > 0, got {settings['horizon']}")
    return selected


def _reference_value_function(cfg: DictConfig, problem_cfg: Mapping[str, Any], name: str, offset: float | None):
    """The grid reference of value ``name``; for the R-CLVF with a given ``offset`` (``a``) it is solved
    with that offset, and a reference file must have been solved with it."""
    from neural_ras.grid.value_function import GridValueFunction

    if cfg.validation.reference == "file":
        ref_vf = GridValueFunction.load(cfg.validation.path)
        ref_offset = ref_vf.meta.get("a")
        if name == "rclvf" and offset is not None and ref_offset is not None and abs(ref_offset - offset) > 1e-9:
            raise ValueError(
                f"validation.path {cfg.validation.path} is an R-CLVF with offset a = {ref_offset}, but the network "
                f"is trained with value_settings.rclvf_offset = {offset}; they must be the same function"
            )
        return ref_vf
    from neural_ras.grid.solver import SolverSettings, solve_value

    overrides = {"shape": list(cfg.validation.grid_shape)} if cfg.validation.grid_shape else None
    if name == "rclvf" and offset is not None:
        problem_cfg = {**problem_cfg, "rclvf_offset": offset}
    problem = Problem.from_config(problem_cfg, overrides)
    settings = SolverSettings.from_config({"accuracy": cfg.validation.accuracy})
    return solve_value(problem, name, settings)


def build_reference(
    cfg: DictConfig, name: str, settings: dict[str, Any]
) -> tuple[GridReference | None, dict[str, Any]]:
    """The validation reference of value ``name`` (None for ``validation.reference=none``) and the
    settings completed from it (the R-CLVF offset ``a`` when the problem leaves it open)."""
    if cfg.validation.reference == "none":
        return None, settings
    problem_cfg = _plain(cfg.problem)
    ref_vf = _reference_value_function(cfg, problem_cfg, name, settings.get("rclvf_offset"))
    grid = ref_vf.grid
    problem = Problem.from_config(problem_cfg)
    settings = dict(settings)
    if name == "rclvf" and settings.get("rclvf_offset") is None and problem.rclvf_offset is None:
        settings["rclvf_offset"] = float(ref_vf.meta["a"])
    spec = value_spec(
        problem, name, settings.get("horizon"), settings.get("rclvf_offset"), settings.get("divergence_cap")
    )
    times = slice_times(math.inf if spec.stationary else spec.horizon, int(cfg.validation.slices))
    frames = reference_from_value_function(ref_vf, grid, times, name=name)
    level = cfg.validation.level
    mask = None
    if spec.kind == "rclvf":
        caps = [c for c in (ref_vf.meta.get("divergence_cap"), spec.cap) if c is not None]
        inside = frames.values[0] < 0.95 * min(caps) if caps else torch.isfinite(frames.values[0])
        mask = inside
        if level == "auto":
            if problem.forever_obstacle is not None:
                level = compute_im_level(dataclasses.replace(problem, grid=grid), ref_vf)
            else:
                level = float(frames.values[0][inside].median())
    level = 0.0 if level == "auto" else float(level)
    reference = GridReference(name, grid, times, frames.values, level, float(cfg.validation.band), mask)
    return reference, settings


def _instantiate_group(group: DictConfig | None) -> list[Any]:
    return [hydra.utils.instantiate(node) for node in (group or {}).values() if node is not None]


def _is_rank_zero() -> bool:
    return os.environ.get("LOCAL_RANK", "0") == "0" and os.environ.get("NODE_RANK", "0") == "0"


def write_metrics(run_dir: Path, report: VerificationReport | None, extra: dict[str, Any]) -> None:
    """``metrics.json``: the final report (when there is a reference) and run facts."""
    payload = {**extra, "verification": None if report is None else json.loads(report.to_json())}
    with atomic_path(run_dir / "metrics.json") as tmp:
        tmp.write_text(json.dumps(payload, indent=2))


def save_figure(module: ValueFunctionModule, reference: GridReference | None, run_dir: Path) -> None:
    """``figures/<value>.png``: neural level sets over the grid's at the first reference slice."""
    import matplotlib

    matplotlib.use("Agg")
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
    with atomic_path(run_dir / "figures" / f"{module.spec.name}.png") as tmp:
        fig.savefig(tmp, dpi=110, bbox_inches="tight")
    plt.close(fig)


def train_value(cfg: DictConfig, name: str, run_dir: Path) -> TrainResult:
    """Train value ``name`` into ``run_dir`` (resolved config, checkpoints, logs, metrics, figure)."""
    cfg = cfg.copy()
    with open_dict(cfg):
        cfg.value = name
        cfg.output_dir = str(run_dir)
    settings = value_settings_for(cfg, name)
    reference, settings = build_reference(cfg, name, settings)
    with open_dict(cfg):
        cfg.value_settings = settings
        cfg.per_value = {}
        if reference is None and str(cfg.validation.monitor).startswith("val/"):
            cfg.validation.monitor = None
    L.seed_everything(int(cfg.seed), workers=True, verbose=False)
    module = ValueFunctionModule(
        problem=_plain(cfg.problem),
        value=name,
        model=_plain(cfg.model),
        value_settings=settings,
        sampler=_plain(cfg.sampler),
        optim=_plain(cfg.optim),
        loss=_plain(cfg.loss),
        reference=reference,
    )
    run_dir.mkdir(parents=True, exist_ok=True)
    if _is_rank_zero():
        with atomic_path(run_dir / "config.yaml") as tmp:
            tmp.write_text(OmegaConf.to_yaml(cfg, resolve=True))
    callbacks_cfg = cfg.callbacks.copy()
    if cfg.validation.monitor is None and "best" in callbacks_cfg:
        with open_dict(callbacks_cfg):
            del callbacks_cfg["best"]
    extra_trainer: dict[str, Any] = {}
    if reference is None:
        extra_trainer["limit_val_batches"] = 0
    trainer = hydra.utils.instantiate(
        cfg.trainer, callbacks=_instantiate_group(callbacks_cfg), logger=_instantiate_group(cfg.logger), **extra_trainer
    )
    start, cpu_start = time.perf_counter(), time.process_time()
    trainer.fit(module, ckpt_path=cfg.ckpt_path)
    wall, cpu = time.perf_counter() - start, time.process_time() - cpu_start
    trainer.save_checkpoint(run_dir / "checkpoints" / "last.ckpt")
    final_loss = float(trainer.callback_metrics.get("train/loss", torch.tensor(math.nan)))
    report = compare_on_reference(module.value_function(), reference) if reference is not None else None
    if _is_rank_zero():
        extra = {"value": name, "problem": module.problem.name, "wall_time_s": wall, "cpu_time_s": cpu,
                 "steps": trainer.global_step, "final_loss": final_loss}
        write_metrics(run_dir, report, extra)
        if cfg.plot:
            save_figure(module, reference, run_dir)
    metrics = None if report is None else report.summary()
    if metrics is not None:
        log.info("%s: %s", name, ", ".join(f"{k}={v:.4g}" for k, v in metrics.items()))
    return TrainResult(name, run_dir, wall, cpu, trainer.global_step, final_loss, metrics)


def run_dir_of(cfg: DictConfig) -> Path:
    """The run folder: Hydra's run dir when Hydra runs (identical across DDP ranks), else ``output_dir``."""
    from hydra.core.hydra_config import HydraConfig

    if HydraConfig.initialized():
        return Path(HydraConfig.get().runtime.output_dir)
    return Path(cfg.output_dir)


def train(cfg: DictConfig) -> list[TrainResult]:
    """Train ``cfg.value`` (or every value for ``value=all``, one subfolder each)."""
    names = check_config(cfg)
    if cfg.get("threads") is not None:
        torch.set_num_threads(int(cfg.threads))
    root = run_dir_of(cfg)
    results = []
    for name in names:
        run_dir = root / name if cfg.value == "all" else root
        results.append(train_value(cfg, name, run_dir))
    return results


@hydra.main(version_base="1.3", config_path=str(config_dir()), config_name="train")
def main(cfg: DictConfig) -> None:
    try:
        train(cfg)
    except TrainingDiverged as err:
        log.error("training diverged: %s", err)
        raise SystemExit(1) from err


if __name__ == "__main__":
    main()
