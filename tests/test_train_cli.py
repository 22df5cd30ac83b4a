"""neural-ras-train: config composition, clear config errors, run folders, exact resume, DDP smoke."""

from __future__ import annotations

import csv
import dataclasses
import os
import subprocess
import sys
from pathlib import Path

import hydra
import pytest
import torch
from lightning.pytorch.callbacks import Callback
from omegaconf import OmegaConf, open_dict
from train_configs import compose_train, stand_in_dependencies

from neural_ras.configs import config_dir
from neural_ras.neural.callbacks import DivergenceGuard, TrainingDiverged
from neural_ras.neural.module import ValueFunctionModule
from neural_ras.problem import Problem
from neural_ras.workflows.train import train
from neural_ras.workflows.train_checks import check_config

TINY = [
    "model.width=16",
    "model.depth=2",
    "sampler.batch_size=64",
    "validation.reference=none",
    "plot=false",
    "trainer.enable_progress_bar=false",
]
EXPERIMENTS = sorted(p.stem for p in (config_dir() / "experiment").glob("*.yaml"))


pytestmark = pytest.mark.usefixtures("one_thread")


def _losses(run_dir: Path) -> dict[int, float]:
    with (run_dir / "csv" / "metrics.csv").open() as fh:
        return {int(r["step"]): float(r["train/loss"]) for r in csv.DictReader(fh) if r.get("train/loss")}


@pytest.mark.parametrize("name", EXPERIMENTS)
def test_experiment_configs_compose_and_instantiate(name, tmp_path):
    cfg = compose_train([f"experiment={name}", f"output_dir={tmp_path}"])
    assert cfg.trainer.inference_mode is False
    settings = OmegaConf.to_container(cfg.value_settings, resolve=True)
    if cfg.value == "rclvf" and settings["rclvf_offset"] is None:
        settings["rclvf_offset"] = 0.1  # normally read from the grid reference
    module = ValueFunctionModule(
        problem=OmegaConf.to_container(cfg.problem, resolve=True),
        value=cfg.value,
        model=OmegaConf.to_container(cfg.model),
        value_settings=settings,
        sampler=OmegaConf.to_container(cfg.sampler, resolve=True),
        optim=OmegaConf.to_container(cfg.optim),
        loss=OmegaConf.to_container(cfg.loss),
    )
    assert module.spec.name == cfg.value
    callbacks = [hydra.utils.instantiate(c) for c in cfg.callbacks.values()]
    loggers = [hydra.utils.instantiate(c) for c in cfg.logger.values()]
    trainer = hydra.utils.instantiate(cfg.trainer, callbacks=callbacks, logger=loggers)
    assert trainer.max_steps == cfg.trainer.max_steps
    assert str(tmp_path) in cfg.callbacks.last.dirpath


@pytest.mark.parametrize("name", EXPERIMENTS)
def test_experiment_configs_train_one_step(name, tmp_path):
    """Each shipped experiment, as shipped (network, batch, sampler, options), trains (fast_dev_run: one step);
    a chained value on stand-in dependencies (:func:`train_configs.stand_in_dependencies`)."""
    cfg = compose_train([f"experiment={name}", f"output_dir={tmp_path}", "+trainer.fast_dev_run=true",
                         "validation.reference=none", "plot=false", "trainer.enable_progress_bar=false"])
    if Problem.from_config(cfg.problem).check_value_name(cfg.value).chained:
        with open_dict(cfg):  # a chained value's target comes from another value function
            cfg.value_settings.chained_to = str(stand_in_dependencies(tmp_path, Problem.from_config(cfg.problem)))
    if cfg.value == "rclvf" and cfg.value_settings.rclvf_offset is None and cfg.problem.rclvf_offset is None:
        with open_dict(cfg):
            cfg.value_settings.rclvf_offset = 0.1  # normally read from the grid reference
    result = train(cfg)[0]
    assert result.steps == 1 and torch.isfinite(torch.tensor(result.final_loss))


@pytest.mark.parametrize(
    "options",
    [
        ["sampler.curriculum=residual", "sampler.pace_points=8", "sampler.band_tau=leading", "loss.residual_power=1"],
        ["supervision=rollouts", "supervision.count=8", "supervision.dt=0.25", "optim.warmup_steps=3"],
        ["init=coarse_grid", "init.steps=6", "init.grid_shape=[41]", "train_step.derivatives=forward"],
    ],
)
def test_training_options_resume_exactly(options, tmp_path):
    """Each option keeps a run resumable to the same losses (its batches are functions of the step and the
    network; the warm start's coarse grid is solved again on resume)."""
    common = [*TINY, "problem=cart1d", "value=reach_1", "logger=csv", "trainer.log_every_n_steps=1",
              "trainer.val_check_interval=4", "trainer.max_steps=10", "sampler.band_fraction=0.25",
              "sampler.curriculum_steps=20", *options]
    full = train(compose_train([*common, f"output_dir={tmp_path / 'full'}"]))[0]
    cfg = compose_train([*common, f"output_dir={tmp_path / 'part'}"])
    with open_dict(cfg):
        cfg.callbacks.stop = {"_target_": "train_configs.StopAt", "step": 4}
    last = train(cfg)[0].run_dir / "checkpoints" / "last.ckpt"
    resumed = train(compose_train([*common, f"output_dir={tmp_path / 'resumed'}", f"ckpt_path={last}"]))[0]
    a, b = _losses(full.run_dir), _losses(resumed.run_dir)
    assert sorted(s for s in b if s >= 4) == list(range(4, 10))
    for s in range(4, 10):
        assert b[s] == pytest.approx(a[s], rel=1e-6, abs=1e-9), (s, a[s], b[s])


@pytest.mark.parametrize(
    ("overrides", "error", "match"),
    [
        (["value=reach_7"], ValueError, "unknown value 'reach_7'"),
        (["problem=cart1d", "value=rclvf", "value_settings.horizon=-1"], ValueError,
         r"value rclvf: value_settings\.horizon must be a finite number > 0"),
        (["model.width=0", "trainer.max_steps=1"], ValueError, "width must be an integer >= 1"),
        (["model.depth=0", "trainer.max_steps=1"], ValueError, "depth must be an integer >= 1"),
        (["value=paper", "ckpt_path=x.ckpt"], ValueError, "not value=paper"),
        (["value=all"], ValueError, r"value=all was renamed: use value=paper \(the paper's values; value=robust"),
        (["ckpt_path=/nonexistent.ckpt"], FileNotFoundError, "does not exist"),
        (["validation.reference=grid"], ValueError, "validation.reference must be"),
        (["trainer.max_steps=0"], ValueError, "max_steps must be >= 1"),
        (["+model.colour=red"], ValueError, "model has unknown keys"),
        (["sampler.focus_fraction=0.5", "trainer.max_steps=1"], ValueError, "needs a focus box"),
        (["sampler.band_fraction=0.5", "sampler.band_pool=0", "trainer.max_steps=1"], ValueError, "band_pool"),
        (["train_step.derivatives=numeric", "trainer.max_steps=1"], ValueError, "train_step.derivatives must be"),
        (["supervision=rollouts", "problem=cart1d", "value=rclvf", "value_settings.horizon=1",
          "value_settings.rclvf_offset=0", "trainer.max_steps=1"], ValueError, "reach tubes only"),
        (["init=coarse_grid", "init.steps=0", "trainer.max_steps=1"], ValueError, "needs init.steps > 0"),
    ],
)
def test_bad_configs_give_clear_errors(overrides, error, match, tmp_path):
    cfg = compose_train([*TINY, f"output_dir={tmp_path}", "logger={}", *overrides])
    with pytest.raises(error, match=match):
        train(cfg)


def test_a_run_that_ends_before_its_curriculum_warns_with_the_share_left_untrained(tmp_path, caplog):
    short = compose_train([*TINY, f"output_dir={tmp_path}", "trainer.max_steps=1000", "sampler.curriculum_steps=4000"])
    with caplog.at_level("WARNING", logger="neural_ras.train"):
        check_config(short)
    assert "trainer.max_steps=1000 ends before the curriculum" in caplog.text and "last 75 %" in caplog.text
    caplog.clear()
    scaled = compose_train([*TINY, f"output_dir={tmp_path}", "trainer.max_steps=1000", "sampler.curriculum_steps=500"])
    with caplog.at_level("WARNING", logger="neural_ras.train"):
        check_config(scaled)
    assert "curriculum" not in caplog.text


def test_run_folder_and_exact_resume(tmp_path):
    # the band share depends on the network, so exact resumption also checks that it is restored state
    common = [*TINY, "problem=cart1d", "value=reach_1", "logger=csv", "trainer.log_every_n_steps=1",
              "trainer.val_check_interval=4", "trainer.max_steps=10", "sampler.band_fraction=0.25",
              "sampler.focus_lo=[-1]", "sampler.focus_hi=[1]", "sampler.focus_fraction=0.25"]
    full = train(compose_train([*common, f"output_dir={tmp_path / 'full'}"]))[0]
    assert {"config.yaml", "metrics.json", "checkpoints", "csv"} <= {p.name for p in full.run_dir.iterdir()}
    saved = OmegaConf.load(full.run_dir / "config.yaml")
    assert saved.value == "reach_1" and saved.problem.name == "cart1d"

    cfg = compose_train([*common, f"output_dir={tmp_path / 'part'}"])
    with open_dict(cfg):
        cfg.callbacks.stop = {"_target_": "train_configs.StopAt", "step": 5}
    part = train(cfg)[0]
    assert part.steps == 5
    last = part.run_dir / "checkpoints" / "last.ckpt"
    resumed = train(compose_train([*common, f"output_dir={tmp_path / 'resumed'}", f"ckpt_path={last}"]))[0]
    assert resumed.steps == 10
    a, b = _losses(full.run_dir), _losses(resumed.run_dir)
    later = sorted(s for s in b if s >= 5)
    assert later, b
    assert len(b) <= len(a) - 4, "the resumed run trains only the steps after the checkpoint, not all ten"
    for s in later:
        assert b[s] == a[s], (s, a[s], b[s])
    # the resumed run ends with the uninterrupted run's weights, optimiser moments and schedule, bit for bit
    ends = [torch.load(run.run_dir / "checkpoints" / "last.ckpt", map_location="cpu", weights_only=False)
            for run in (full, resumed)]
    assert ends[0]["global_step"] == ends[1]["global_step"] == 10
    _assert_bitwise_equal(ends[0]["state_dict"], ends[1]["state_dict"], "state_dict")
    _assert_bitwise_equal(ends[0]["optimizer_states"], ends[1]["optimizer_states"], "optimizer_states")
    _assert_bitwise_equal(ends[0]["lr_schedulers"], ends[1]["lr_schedulers"], "lr_schedulers")
    assert any(not torch.equal(v, ends[0]["state_dict"][k]) for k, v in _start_weights(part).items())


def _start_weights(run) -> dict:
    """The weights the interrupted run stopped at (step 5), to show that the last five steps moved them."""
    return torch.load(run.run_dir / "checkpoints" / "last.ckpt", map_location="cpu", weights_only=False)["state_dict"]


def _assert_bitwise_equal(a, b, where: str) -> None:
    """Nested dicts / lists of tensors and numbers are equal, tensors bit for bit (same dtype and shape)."""
    if isinstance(a, torch.Tensor):
        assert isinstance(b, torch.Tensor) and a.dtype == b.dtype and torch.equal(a, b), where
    elif isinstance(a, dict):
        assert isinstance(b, dict) and a.keys() == b.keys(), where
        for key in a:
            _assert_bitwise_equal(a[key], b[key], f"{where}.{key}")
    elif isinstance(a, (list, tuple)):
        assert isinstance(b, (list, tuple)) and len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b)):
            _assert_bitwise_equal(x, y, f"{where}[{i}]")
    else:
        assert a == b, (where, a, b)


def test_value_paper_trains_every_value(tmp_path):
    results = train(compose_train([*TINY, "problem=cart1d", "value=paper", "value_settings.horizon=1",
                              "value_settings.rclvf_offset=0", "trainer.max_steps=2", "logger={}",
                              f"output_dir={tmp_path}"]))
    assert [r.name for r in results] == ["reach_1", "rclvf"]
    assert all((tmp_path / r.name / "checkpoints" / "last.ckpt").is_file() for r in results)


def test_divergence_guard_stops_with_a_clear_message():
    class _Trainer:
        global_step = 100
        default_root_dir = "/runs/x"

    guard = DivergenceGuard(max_ratio=10, warmup_steps=1)
    guard.on_train_batch_end(_Trainer(), None, {"loss": torch.tensor(1.0)}, None, 0)
    with pytest.raises(TrainingDiverged, match="exceeds 10 x its best"):
        guard.on_train_batch_end(_Trainer(), None, {"loss": torch.tensor(50.0)}, None, 0)
    with pytest.raises(TrainingDiverged, match="loss is nan"):
        guard.on_train_batch_end(_Trainer(), None, {"loss": torch.tensor(float("nan"))}, None, 0)


class PoisonAt(Callback):
    """Sets every weight to NaN after ``step`` steps, so the next loss is NaN."""

    def __init__(self, step: int) -> None:
        self.step = step

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        if trainer.global_step == self.step:
            with torch.no_grad():
                for p in pl_module.parameters():
                    p.fill_(float("nan"))


def test_nan_loss_stops_the_run_and_keeps_the_last_good_checkpoint(tmp_path):
    cfg = compose_train([*TINY, "problem=cart1d", "value=reach_1", "logger={}", "trainer.max_steps=40",
                    "trainer.val_check_interval=2", f"output_dir={tmp_path}"])
    with open_dict(cfg):
        cfg.callbacks.poison = {"_target_": "test_train_cli.PoisonAt", "step": 5}
    with pytest.raises(TrainingDiverged, match="loss is nan at step 6"):
        train(cfg)
    ckpt = torch.load(tmp_path / "checkpoints" / "last.ckpt", map_location="cpu", weights_only=False)
    assert ckpt["global_step"] == 4
    assert all(torch.isfinite(v).all() for v in ckpt["state_dict"].values())


@pytest.mark.slow
def test_ddp_two_cpu_processes(tmp_path):
    """Two gloo ranks, each sampling its own points, one run folder (about a minute on 2 cores)."""
    env = {**os.environ, "NEURAL_RAS_OUTPUT": str(tmp_path), "PYTHONPATH": os.pathsep.join(sys.path)}
    cmd = [sys.executable, "-m", "neural_ras.cli.train", "problem=cart1d", "value=reach_1", "trainer=ddp",
           "trainer.devices=2", "trainer.accelerator=cpu", "trainer.max_steps=4", "trainer.val_check_interval=2",
           "runtime.threads=1", "logger=csv", "plot=false", *TINY]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=240)
    assert proc.returncode == 0, proc.stderr[-3000:]
    runs = list((tmp_path / "train" / "cart1d" / "reach_1").iterdir())
    assert len(runs) == 1, runs
    ckpt = torch.load(runs[0] / "checkpoints" / "last.ckpt", map_location="cpu", weights_only=False)
    assert ckpt["global_step"] == 4


def test_rclvf_reference_must_have_the_trained_offset(tmp_path):
    """An R-CLVF reference solved with another offset ``a`` is another function: a clear error, before training."""
    from neural_ras.grid.settings import SolverSettings
    from neural_ras.ground_truth import solve_value
    from neural_ras.problem import load_problem

    problem = load_problem("cart1d", {"shape": [61]})  # coarser or lower: D_gamma empty, a vacuous reference
    path = solve_value(dataclasses.replace(problem, rclvf_offset=0.0), "rclvf",
        SolverSettings(accuracy="high")).save(tmp_path / "rclvf.npz")
    base = [*TINY, f"output_dir={tmp_path / 'run'}", "logger={}", "problem=cart1d", "value=rclvf",
            "value_settings.horizon=2", "value_settings.divergence_cap=10", "trainer.max_steps=1",
            "validation.reference=file", f"validation.path={path}"]
    with pytest.raises(ValueError, match=r"offset a = 0.0, but the network is trained with .*rclvf_offset = 0.3"):
        train(compose_train([*base, "value_settings.rclvf_offset=0.3"]))
    result = train(compose_train([*base, "value_settings.rclvf_offset=0.0"]))[0]
    assert result.steps == 1
