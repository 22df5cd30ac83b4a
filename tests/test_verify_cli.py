"""``neural-ras-verify``: a tiny trained run against its grid truth, metrics recomputed independently,
the npz layout, gate exit codes, and clear exit-2 errors for missing / truncated / mismatched inputs."""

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
from hydra import compose, initialize_config_dir

from neural_ras.cli.verify import main
from neural_ras.configs import config_dir
from neural_ras.grid.settings import SolverSettings
from neural_ras.grid.value_function import GridValueFunction
from neural_ras.ground_truth import solve_value
from neural_ras.neural.runs import load_value_function
from neural_ras.problem import load_problem
from neural_ras.workflows.train import train


def train_tiny(out: Path, value: str = "reach_1", steps: int = 30) -> Path:
    """A cart1d run of a few steps (no validation reference: fast)."""
    overrides = [
        "problem=cart1d",
        f"value={value}",
        f"output_dir={out}",
        f"trainer.max_steps={steps}",
        "trainer.val_check_interval=10",
        "trainer.enable_progress_bar=false",
        "sampler.batch_size=256",
        "validation.reference=none",
        "logger=csv",
        "plot=false",
        "runtime.threads=1",
    ]
    with initialize_config_dir(config_dir=str(config_dir()), version_base="1.3"):
        cfg = compose("train", overrides=overrides)
    train(cfg)
    return out


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    return train_tiny(tmp_path_factory.mktemp("train") / "reach_1")


def verify(args: list[str]) -> int:
    with pytest.raises(SystemExit) as exc:
        main(args)
    return int(exc.value.code)


def copy_run(run_dir: Path, tmp_path: Path) -> Path:
    dst = tmp_path / "run"
    shutil.copytree(run_dir, dst)
    return dst


def test_report_metrics_and_npz_match_an_independent_computation(run_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "verify"
    assert verify([str(run_dir), "grid_shape=[81]", "accuracy=medium", f"output_dir={out}", "slices=3"]) == 0
    report = json.loads((out / "verification.json").read_text())
    assert report["value"] == "reach_1" and report["problem"] == "cart1d" and report["passed"]
    assert len(report["slices"]) == 3 and report["level"] == 0.0

    neural_file = GridValueFunction.load(out / "neural_values.npz")
    assert neural_file.kind == "reach" and neural_file.grid.shape == (81,)
    assert neural_file.times.tolist() == pytest.approx([-1.0, -0.5, 0.0])
    with np.load(out / "neural_values.npz") as data:
        assert {"values", "times", "meta", "axis_0"} <= set(data.files)
        assert json.loads(str(data["meta"]))["source"] == "neural"

    problem = load_problem("cart1d", {"shape": [81]})
    truth = solve_value(problem, "reach_1", SolverSettings(accuracy="medium"))
    net = load_value_function(run_dir)
    states = problem.grid.states().reshape(-1, 1)
    for k, t in enumerate([-1.0, -0.5, 0.0]):
        v = net.value(states, t).to(torch.float64)
        np.testing.assert_allclose(neural_file.values[k].numpy(), v.numpy(), atol=1e-6)
        ref = truth.value(states, t)
        row = report["slices"][k]
        assert row["t"] == pytest.approx(t)
        assert row["mse"] == pytest.approx(float(((v - ref) ** 2).mean()), rel=1e-6)
        a, b = v <= 0, ref <= 0
        union = int((a | b).sum())
        assert row["iou"] == pytest.approx(int((a & b).sum()) / union if union else 1.0)
        assert row["false_safe"] == pytest.approx(float((a & ~b).double().mean()))
        assert row["false_unsafe"] == pytest.approx(float((~a & b).double().mean()))
        near = (ref.abs() < 0.1)
        assert row["max_error_band"] == pytest.approx(float((v - ref).abs()[near].max()), rel=1e-6)
    assert (out / "figures" / "reach_1.png").stat().st_size > 0


def test_gates_set_the_exit_code(run_dir: Path, tmp_path: Path) -> None:
    common = [str(run_dir), "grid_shape=[41]", "accuracy=low", "plot=false", f"output_dir={tmp_path / 'v'}"]
    assert verify([*common, "gates.max_false_safe=1.0", "gates.min_iou=0.0"]) == 0
    assert verify([*common, "gates.min_iou=1.01"]) == 1
    assert verify([*common, "gates.max_mse=-1"]) == 1
    report = json.loads((tmp_path / "v" / "verification.json").read_text())
    assert report["passed"] is False and report["failures"][0].startswith("max_mse")


def test_reference_file_is_used_and_checked(run_dir: Path, tmp_path: Path) -> None:
    problem = load_problem("cart1d", {"shape": [41]})
    reach = solve_value(problem, "reach_1", SolverSettings(accuracy="low"))
    good = reach.save(tmp_path / "reach_1.npz")
    assert verify([str(run_dir), "reference=file", f"path={good}", "plot=false", f"output_dir={tmp_path / 'v'}"]) == 0
    report = json.loads((tmp_path / "v" / "verification.json").read_text())
    assert report["reference"] == {"file": str(good)} and report["grid"]["shape"] == [41]
    wrong = solve_value(problem, "rclvf", SolverSettings(accuracy="low")).save(tmp_path / "rclvf.npz")
    assert verify([str(run_dir), "reference=file", f"path={wrong}", "plot=false"]) == 2


def test_bad_inputs_exit_2_naming_the_file(run_dir: Path, tmp_path: Path, capsys) -> None:
    assert verify([str(tmp_path / "nowhere")]) == 2
    assert "does not exist" in capsys.readouterr().err

    no_config = copy_run(run_dir, tmp_path / "a")
    (no_config / "config.yaml").unlink()
    assert verify([str(no_config)]) == 2
    assert "config.yaml" in capsys.readouterr().err

    truncated_config = copy_run(run_dir, tmp_path / "b")
    text = (truncated_config / "config.yaml").read_text()
    (truncated_config / "config.yaml").write_text(text[: len(text) // 3] + "\n  bad: [unclosed\n")
    assert verify([str(truncated_config)]) == 2
    assert "config.yaml" in capsys.readouterr().err

    no_ckpt = copy_run(run_dir, tmp_path / "c")
    shutil.rmtree(no_ckpt / "checkpoints")
    assert verify([str(no_ckpt)]) == 2
    assert "checkpoint" in capsys.readouterr().err

    truncated_ckpt = copy_run(run_dir, tmp_path / "d")
    for ckpt in (truncated_ckpt / "checkpoints").glob("*.ckpt"):
        data = ckpt.read_bytes()
        ckpt.write_bytes(data[: len(data) // 2])
    assert verify([str(truncated_ckpt)]) == 2
    err = capsys.readouterr().err
    assert ".ckpt" in err and "unreadable" in err

    mismatched = copy_run(run_dir, tmp_path / "e")
    config = mismatched / "config.yaml"
    config.write_text(config.read_text().replace("name: cart1d", "name: cart1d_renamed", 1))
    assert verify([str(mismatched)]) == 2
    assert "does not match" in capsys.readouterr().err

    assert verify([str(run_dir), "no_such_option=1"]) == 2
    assert verify([str(run_dir), "slices=1"]) == 2
    assert verify([str(run_dir), "gates.min_iuo=0.5"]) == 2


def test_console_module_exit_code(run_dir: Path, tmp_path: Path) -> None:
    env = {**os.environ, "MPLBACKEND": "Agg"}
    cmd = [sys.executable, "-m", "neural_ras.cli.verify", str(run_dir), "grid_shape=[41]", "accuracy=low",
           "plot=false", f"output_dir={tmp_path / 'v'}", "gates.min_iou=1.01"]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env)
    assert res.returncode == 1, res.stderr[-2000:]
    assert "gate failed: min_iou" in res.stderr


def test_without_arguments_run_dir_is_required(capsys) -> None:
    assert verify([]) == 2
    err = capsys.readouterr().err
    assert err.splitlines() == ["neural-ras-verify: error: the following arguments are required: RUN_DIR (usage: "
                                "neural-ras-verify [-h] RUN_DIR [key=value ...])"]  # one line; the options optional


def test_options_are_composed_by_hydra_and_a_renamed_key_is_refused(run_dir: Path, tmp_path: Path, capsys) -> None:
    from neural_ras.cli.verify import build_settings
    from neural_ras.workflows.verify import GateBounds, VerifySettings

    settings = build_settings(["reference=file", f"path={tmp_path}", "slices=3", "gates.min_iou=0.5"])
    assert settings == VerifySettings(reference="file", path=str(tmp_path), slices=3, gates=GateBounds(min_iou=0.5))
    assert settings.accuracy == "high" and settings.output_folder(run_dir) == run_dir / "verify"
    assert verify([str(run_dir), f"grid_values={tmp_path / 'reach_1.npz'}"]) == 2
    assert capsys.readouterr().err.strip().splitlines() == [
        "neural-ras-verify: error: grid_values was renamed: use reference=file path=<npz>"]
    assert verify([str(run_dir), f"path={tmp_path}"]) == 2  # a path without reference=file is not silently solved
    assert "path is given but reference is solve: set reference=file" in capsys.readouterr().err
    assert verify([str(run_dir), "reference=none"]) == 2
    assert "reference=none compares nothing" in capsys.readouterr().err


def test_a_reference_folder_holds_the_value_file(run_dir: Path, tmp_path: Path) -> None:
    problem = load_problem("cart1d", {"shape": [41]})
    solve_value(problem, "reach_1", SolverSettings(accuracy="low")).save(tmp_path / "grid" / "reach_1.npz")
    out = tmp_path / "v"
    assert verify([str(run_dir), "reference=file", f"path={tmp_path / 'grid'}", "plot=false", f"output_dir={out}"]) == 0
    report = json.loads((out / "verification.json").read_text())
    assert report["reference"] == {"file": str(tmp_path / "grid" / "reach_1.npz")}
