"""``neural-ras-ras source=neural runs=<dir>``: tiny trained cart runs drive Algorithm 1, the grid
certifies; the report's certification block is checked against independent runs, and bad run
folders give clear errors."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from neural_ras.certification import neural_margin, neural_problem, set_overlap
from neural_ras.ground_truth import load_grid_values
from neural_ras.neural.runs import RunInputError, load_neural_values
from neural_ras.problem import load_problem
from neural_ras.propagation import PropagationSettings, propagate
from neural_ras.propagation.modes import PaperMode
from neural_ras.workflows.train import train_runs

QUICK_TRAIN = [
    "trainer.max_steps=40",
    "trainer.val_check_interval=20",
    "trainer.enable_progress_bar=false",
    "sampler.batch_size=256",
    "sampler.curriculum_steps=20",
    "validation.reference=none",
    "logger=csv",
    "plot=false",
    "runtime.threads=1",
]
RCLVF = ["value_settings.horizon=10", "value_settings.divergence_cap=10", "value_settings.rclvf_offset=0.0"]


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("runs") / "cart1d"
    problem = load_problem("cart1d")
    train_runs("cart1d", root, PaperMode(problem).value_names(), QUICK_TRAIN, per_value={"rclvf": RCLVF})
    return root


def ras(args: list[str], cwd: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "MPLBACKEND": "Agg"}
    cmd = [sys.executable, "-m", "neural_ras.cli.ras", *args]
    return subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=600)


def test_neural_ras_cli_report_matches_independent_runs(runs: Path, tmp_path: Path) -> None:
    out, grid_dir = tmp_path / "out", tmp_path / "grid"
    common = ["problem=cart1d", "grid.shape=[101]", "candidates.shape=[21]", f"grid_dir={grid_dir}",
              "solver.accuracy=medium", "ras.stabilize_budget=5.0"]
    res = ras([*common, "source=neural", f"runs={runs}", f"output_dir={out}", "robustness.seeds=1"], tmp_path)
    assert res.returncode == 0, res.stderr[-4000:]
    report = json.loads((out / "report.json").read_text())
    cert = report["certification"]
    assert report["source"] == "neural" and report["runs"] == str(runs)
    with np.load(out / "ras.npz") as data:
        accepted = torch.from_numpy(data["accepted"])
        states = torch.from_numpy(data["states"])
        names = [str(n) for n in data["reason_names"]]
        reasons = data["reason"]
    assert int(accepted.sum()) == cert["certified"] == report["accepted"]
    # no disturbance: re-running the certified procedure (grid checks included) accepts every certified state
    assert [run["failed"] for run in report["robustness"]["runs"]] == [0, 0]
    assert {"GRID_REACH", "GRID_AVOID", "GRID_STABILIZE"} <= set(names)
    grid_removed = int(np.isin(reasons, [names.index(n) for n in ("GRID_REACH", "GRID_AVOID", "GRID_STABILIZE")]).sum())
    assert grid_removed == cert["grid_removed"] == sum(cert["grid_removed_reasons"].values())
    assert (cert["neural_accepted"] - cert["grid_removed"] - cert["removed_otherwise"] + cert["gained"]
            == cert["certified"])

    problem = load_problem("cart1d", {"shape": [101]})
    settings = PropagationSettings(stabilize_budget=5.0)
    names = PaperMode(problem).value_names()
    grid_values = load_grid_values(problem, grid_dir, names)
    grid_only = propagate(problem, grid_values, states, settings=settings)
    neural = load_neural_values(problem, runs, names=names)
    margin = neural_margin(problem, neural, grid_values, settings)
    assert report["neural_margin"]["error_ratio"] == pytest.approx(margin.error_ratio)
    assert report["neural_margin"]["margin"] == pytest.approx(margin.margin)
    neural_settings = margin.apply(settings)
    assert report["settings"]["acs"]["sample_margin"] == pytest.approx(neural_settings.acs.sample_margin)
    assert report["neural_stabilize_rate"] == 0.5  # conf/ras.yaml
    neural_alone = propagate(neural_problem(problem, 0.5), neural, states, settings=neural_settings)
    assert cert["neural_accepted"] == int(neural_alone.accepted.sum())
    assert cert["grid_only_accepted"] == int(grid_only.accepted.sum())
    # the equalities above and below must not hold vacuously on empty sets
    assert int(accepted.sum()) > 0 and int(grid_only.accepted.sum()) > 0 and int(neural_alone.accepted.sum()) > 0
    assert int((~accepted).sum()) > 0
    overlap = set_overlap(accepted, grid_only.accepted)
    assert cert["iou"] == pytest.approx(overlap["iou"])
    assert cert["only_certified"] == overlap["only_a"] and cert["only_grid"] == overlap["only_b"]
    assert int((accepted & ~neural_alone.accepted).sum()) == cert["gained"]
    assert (out / "ras.png").stat().st_size > 0

    same = ras([*common, f"output_dir={tmp_path / 'grid_out'}"], tmp_path)
    assert same.returncode == 0, same.stderr[-4000:]
    assert "certification" not in json.loads((tmp_path / "grid_out" / "report.json").read_text())


def test_neural_ras_cli_bad_runs_folder(runs: Path, tmp_path: Path) -> None:
    res = ras(["problem=cart1d", "source=neural", f"runs={tmp_path / 'none'}", f"output_dir={tmp_path}"], tmp_path)
    assert res.returncode != 0
    assert "runs folder" in res.stderr and "does not exist" in res.stderr


def test_load_neural_values_checks_the_layout(runs: Path, tmp_path: Path) -> None:
    problem = load_problem("cart1d")
    names = PaperMode(problem).value_names()
    values = load_neural_values(problem, runs, names=names)
    assert sorted(values) == sorted(names)
    assert values["rclvf"].meta["divergence_cap"] == 10
    with pytest.raises(RunInputError, match="needs runs="):
        load_neural_values(problem, None, names=names)
    partial = tmp_path / "partial"
    shutil.copytree(runs / "reach_1", partial / "reach_1")
    with pytest.raises(RunInputError, match=r"lacks runs \['rclvf'\]"):
        load_neural_values(problem, partial, names=names)
    swapped = tmp_path / "swapped"
    shutil.copytree(runs / "reach_1", swapped / "rclvf")
    shutil.copytree(runs / "reach_1", swapped / "reach_1")
    with pytest.raises(RunInputError, match="expected 'rclvf'"):
        load_neural_values(problem, swapped, names=names)
