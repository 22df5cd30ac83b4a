"""The tools on bad input, hostile files and failed resumes: exit codes (0 ok, 1 failed gate or diverged
training, 2 bad input, 3 internal error) with one line naming the key or file, nothing written outside the
output root or before a check, no history lost, no code run from a checkpoint, no vacuous verification."""

from __future__ import annotations

import os
import pathlib
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.errors import ConfigCompositionException
from omegaconf import open_dict
from train_configs import compose_train

from neural_ras.cli.verify import main as verify_main
from neural_ras.configs import config_dir
from neural_ras.workflows.train import train

TINY = ["problem=cart1d", "model.width=16", "model.depth=2", "sampler.batch_size=64", "validation.reference=none",
        "plot=false", "trainer.enable_progress_bar=false", "runtime.threads=1", "logger=csv",
        "trainer.log_every_n_steps=1", "trainer.val_check_interval=5"]
CART_RCLVF = ["value=rclvf", "value_settings.horizon=1", "value_settings.rclvf_offset=0",
              "value_settings.divergence_cap=2.2"]

pytestmark = pytest.mark.usefixtures("one_thread")


def _tool(tool: str, *args: str, cwd: Path, env: dict | None = None) -> subprocess.CompletedProcess:
    env = {**os.environ, "MPLBACKEND": "Agg", "OMP_NUM_THREADS": "1", **(env or {})}
    if "HYDRA_FULL_ERROR" not in (env or {}):
        env.pop("HYDRA_FULL_ERROR", None)
    cmd = [sys.executable, "-m", f"neural_ras.cli.{tool}", *args]
    return subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=300)


def _one_error_line(res: subprocess.CompletedProcess, tool: str) -> str:
    assert "Traceback" not in res.stderr, res.stderr[-3000:]
    lines = [line for line in res.stderr.splitlines() if line.startswith(f"neural-ras-{tool}: error: ")]
    assert len(lines) == 1, res.stderr[-3000:]
    return lines[0]


def _verify(args: list[str]) -> int:
    with pytest.raises(SystemExit) as exc:
        verify_main(args)
    return int(exc.value.code)


@pytest.fixture(scope="module")
def reach_run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("runs") / "reach_1"
    train(compose_train([*TINY, "value=reach_1", f"output_dir={out}", "trainer.max_steps=10"]))
    return out


def test_run_tool_maps_errors_to_exit_codes(capsys, monkeypatch) -> None:
    from neural_ras.cli.errors import run_tool
    from neural_ras.neural.callbacks import TrainingDiverged

    def exit_code(body, **kwargs) -> int:
        with pytest.raises(SystemExit) as exc:
            run_tool("neural-ras-x", body, **kwargs)
        return int(exc.value.code)

    def bad_input():
        raise ValueError("grid.shape must be a list\n    full_key: grid.shape")

    def diverged():
        raise TrainingDiverged("loss is nan at step 6")

    def bug():
        raise RuntimeError("an internal bug")

    monkeypatch.delenv("HYDRA_FULL_ERROR", raising=False)
    assert exit_code(lambda: None) == 0 and exit_code(lambda: 1) == 1
    assert exit_code(bad_input) == 2
    err = capsys.readouterr().err
    assert err == "neural-ras-x: error: grid.shape must be a list; full_key: grid.shape\n"
    assert exit_code(diverged, failures=(TrainingDiverged,)) == 1
    assert capsys.readouterr().err == "neural-ras-x: error: loss is nan at step 6\n"
    assert exit_code(bug) == 3
    err = capsys.readouterr().err
    assert "Traceback" in err and err.endswith("internal error (please report it): an internal bug\n")
    monkeypatch.setenv("HYDRA_FULL_ERROR", "1")
    assert exit_code(bad_input) == 2
    assert "Traceback" in capsys.readouterr().err
    assert os.environ["HYDRA_FULL_ERROR"] == "1"


def test_hydra_override_errors_exit_2_with_one_line(tmp_path: Path) -> None:
    res = _tool("grid", "problem=cart1d", "grid.shapee=[41]", f"output_dir={tmp_path / 'out'}", cwd=tmp_path)
    assert res.returncode == 2
    assert "grid.shapee" in _one_error_line(res, "grid")
    assert not (tmp_path / "out").exists()
    full = _tool("grid", "problem=cart1d", "grid.shape=41", f"output_dir={tmp_path / 'out'}", cwd=tmp_path,
                 env={"HYDRA_FULL_ERROR": "1"})
    assert full.returncode == 2 and "Traceback" in full.stderr
    assert "grid.shape must be a list with one entry per state dimension, got 41" in full.stderr
    assert not list((tmp_path / "out").glob("*.npz"))


def test_a_problem_name_cannot_escape_the_output_root(tmp_path: Path) -> None:
    root = tmp_path / "a" / "b"
    res = _tool("grid", "problem=cart1d", "problem.name=../../escape", f"paths.output_root={root}", cwd=tmp_path)
    assert res.returncode == 2
    assert "problem.name must be a plain file name" in _one_error_line(res, "grid")
    assert sorted(p.name for p in tmp_path.iterdir()) == [], "nothing may be created, inside or outside the root"


def test_corrupt_value_files_exit_2_naming_the_file(tmp_path: Path) -> None:
    grid_dir = tmp_path / "grid"
    grid_dir.mkdir()
    (grid_dir / "reach_1.npz").write_bytes(b"PK\x03\x04 truncated")
    res = _tool("ras", "problem=cart1d", "grid.shape=[41]", f"grid_dir={grid_dir}", f"output_dir={tmp_path / 'r'}",
                "plot=false", cwd=tmp_path)
    assert res.returncode == 2
    assert f"{grid_dir / 'reach_1.npz'} is not a readable value file" in _one_error_line(res, "ras")
    assert not (grid_dir / "rclvf.npz").exists(), "nothing is solved before every file is checked"


def _compose(config: str, tmp_path: Path, *overrides: str):
    with initialize_config_dir(config_dir=str(config_dir()), version_base="1.3"):
        return compose(config, overrides=["problem=paper_di1", "grid.shape=[21,21]", "solver.accuracy=low",
                                          f"output_dir={tmp_path / 'o'}", "plot=false", *overrides])


@pytest.mark.parametrize(
    ("config", "override", "key"),
    [("grid", "values=reach_1", "values"), ("grid", "value_set=7", None), ("ras", "ras.seed=abc", "ras.seed"),
     ("ras", "gate.beta=x", "gate.beta"), ("ras", "runtime.threads=two", "runtime.threads"),
     ("ras", "ras.acs.bogus=1", "ras.acs.bogus"), ("grid", "solver.cfl=fast", "solver.cfl")],
)
def test_a_bad_type_or_key_is_refused_by_the_schema_naming_it(tmp_path: Path, config: str, override: str,
                                                               key: str | None) -> None:
    """Every section of every tool is a schema: OmegaConf refuses an unknown key or a value of the wrong type
    while Hydra composes, before any work, naming the full key."""
    if key is None:  # a str key takes any scalar: the workflow's own check names it
        from neural_ras.workflows.grid import run_grid

        with pytest.raises(ValueError, match="value_set='7' is not a value set"):
            run_grid(_compose(config, tmp_path, override))
        return
    with pytest.raises(ConfigCompositionException) as err:
        _compose(config, tmp_path, override)
    assert f"full_key: {key}" in str(err.value.__cause__)


@pytest.mark.parametrize(
    ("config", "overrides", "message"),
    [
        ("grid", ["grid.shape=41"], r"grid\.shape must be a list with one entry per state dimension, got 41"),
        ("grid", ["grid.shape=[a,b]"], r"grid\.shape must be a list of integers >= 2, got \['a', 'b'\]"),
        ("grid", ["grid.shape=[41.7,41]"], r"grid\.shape must be a list of integers >= 2, got \[41\.7, 41\]"),
        ("grid", ["problem.gamma=abc"], r"problem\.gamma must be a finite number > 0, got 'abc'"),
        ("grid", ["problem.gamma=inf"], r"problem\.gamma must be a finite number, got inf"),
        ("ras", ["robustness.seeds=-3"], r"robustness\.seeds must be an integer >= 0, got -3"),
        ("ras", ["robustness.policies=[uniform,storm]"], r"robustness\.policies must be a list of"),
        ("ras", ["candidates.shape=[5.5,5]"], r"candidates\.shape must be a list of integers"),
        ("ras", ["ras.substeps=1000000"], r"PropagationSettings\.substeps must be an integer >= 1 and <= 1000"),
        ("ras", ["source=neural", "runs=x", "checkpoint=worst"], r"checkpoint must be one of \['best', 'last'\]"),
        ("ras", ["ras.mode=robust", "ras.draws=4"], r"draws=4 with sampling 'value_optimal'"),
    ],
)
def test_bad_overrides_name_their_key_before_any_work(tmp_path: Path, config: str, overrides: list[str],
                                                      message: str) -> None:
    from neural_ras.workflows.grid import run_grid
    from neural_ras.workflows.ras import run_ras

    run = run_grid if config == "grid" else run_ras
    extra = [f"grid_dir={tmp_path / 'g'}"] if config == "ras" else []
    with pytest.raises(ValueError, match=message):
        run(_compose(config, tmp_path, *extra, *overrides))
    assert not (tmp_path / "o").exists() and not (tmp_path / "g").exists()


@pytest.mark.skipif(torch.cuda.is_available(), reason="needs a machine without CUDA")
def test_an_unavailable_device_is_a_clear_error(tmp_path: Path) -> None:
    from neural_ras.workflows.ras import run_ras

    with pytest.raises(ValueError, match=r"ras: PropagationSettings\.device 'cuda' is not available here"):
        run_ras(_compose("ras", tmp_path, "ras.device=cuda"))


def test_verify_bad_options_and_files_exit_2(reach_run: Path, tmp_path: Path, capsys, monkeypatch) -> None:
    import neural_ras.workflows.verify as verify_workflow

    assert _verify([str(reach_run), "checkpoint=worst"]) == 2  # used to fall back to last.ckpt silently
    assert "checkpoint must be one of ['best', 'last'], got 'worst'" in capsys.readouterr().err
    assert _verify([str(reach_run), "grid_shape=41"]) == 2  # the schema's types, checked by OmegaConf
    assert ("Error merging override grid_shape=41 (Invalid value assigned: int is not a ListConfig, list or tuple; "
            "full_key: grid_shape") in capsys.readouterr().err
    assert _verify([str(reach_run), "grid_shape=[1]"]) == 2  # the values, checked by the settings
    assert "grid_shape must be a list of integers >= 2, got [1]" in capsys.readouterr().err
    assert _verify([str(reach_run), "slices=abc"]) == 2
    assert ("Error merging override slices=abc (Value 'abc' of type 'str' could not be converted to Integer; "
            "full_key: slices") in capsys.readouterr().err
    assert _verify([str(reach_run), "slices=1"]) == 2
    assert "slices must be an integer >= 2, got 1" in capsys.readouterr().err
    random = tmp_path / "random.npz"
    random.write_bytes(os.urandom(2048))
    assert _verify([str(reach_run), "reference=file", f"path={random}", "plot=false"]) == 2  # was 1, a gate failed
    assert f"{random} is not a readable value file" in capsys.readouterr().err

    def never(*args, **kwargs):
        raise AssertionError("the comparison ran before the output folder was checked")

    monkeypatch.setattr(verify_workflow, "build_reference", never)
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    assert _verify([str(reach_run), "grid_shape=[21]", f"output_dir={blocker / 'verify'}"]) == 2
    assert "output_dir" in capsys.readouterr().err


def test_verify_refuses_a_reference_of_another_function(reach_run: Path, tmp_path: Path, capsys) -> None:
    import dataclasses

    from neural_ras.grid.settings import SolverSettings
    from neural_ras.ground_truth import solve_value
    from neural_ras.problem import load_problem
    from neural_ras.sets import Ball

    problem = load_problem("cart1d", {"shape": [41]})
    same = solve_value(problem, "reach_1", SolverSettings(accuracy="low")).save(tmp_path / "same" / "reach_1.npz")
    out = f"output_dir={tmp_path / 'v'}"
    assert _verify([str(reach_run), "reference=file", f"path={same}", "plot=false", out]) == 0
    other = dataclasses.replace(problem, targets=(Ball([0.0], 0.4),))  # same problem name and value name
    path = solve_value(other, "reach_1", SolverSettings(accuracy="low")).save(tmp_path / "other" / "reach_1.npz")
    assert _verify([str(reach_run), "reference=file", f"path={path}", "plot=false", out]) == 2
    assert "target: file 'Ball(center=[0.0], radius=0.4" in capsys.readouterr().err


def test_an_empty_comparison_is_an_error_not_a_pass(tmp_path: Path, capsys) -> None:
    run = tmp_path / "rclvf"
    train(compose_train([*TINY, *CART_RCLVF, f"output_dir={run}", "trainer.max_steps=4"]))
    # the cart's R-CLVF on 41 nodes at medium accuracy sits at its cap everywhere: no node to compare
    assert _verify([str(run), "grid_shape=[41]", "accuracy=medium", "plot=false", f"output_dir={tmp_path / 'v'}"]) == 2
    err = capsys.readouterr().err
    assert "divergence cap" in err and "vacuously" in err
    assert not (tmp_path / "v" / "verification.json").exists()
    validated = compose_train([*TINY, *CART_RCLVF, f"output_dir={tmp_path / 'val'}", "trainer.max_steps=4",
                               "validation.reference=solve", "validation.grid_shape=[41]",
                               "validation.accuracy=medium"])
    with pytest.raises(ValueError, match=r"divergence cap .* vacuously"):
        train(validated)
    assert not (tmp_path / "val" / "checkpoints").exists()


def _crafted(path: Path, marker: Path) -> None:
    """A checkpoint whose unpickling creates ``marker`` (any code could run instead)."""

    class Payload:
        def __reduce__(self):
            return pathlib.Path.touch, (marker,)

    torch.save({"state_dict": {}, "hyper_parameters": {}, "payload": Payload()}, path)


def test_a_crafted_checkpoint_is_refused_unread(reach_run: Path, tmp_path: Path, capsys) -> None:
    from neural_ras.neural.runs import load_value_function

    run = tmp_path / "run"
    shutil.copytree(reach_run, run)
    marker = tmp_path / "code_ran"
    for name in ("best.ckpt", "last.ckpt"):
        _crafted(run / "checkpoints" / name, marker)
    with pytest.raises(ValueError, match="refused without being unpickled"):
        load_value_function(run)
    assert _verify([str(run), "plot=false"]) == 2
    assert "refused without being unpickled" in capsys.readouterr().err
    out = tmp_path / "resumed"
    with pytest.raises(ValueError, match="refused without being unpickled"):
        train(compose_train([*TINY, "value=reach_1", f"output_dir={out}",
                             f"ckpt_path={run / 'checkpoints' / 'last.ckpt'}"]))
    assert not marker.exists()
    assert not (out / "config.yaml").exists()


def test_a_resume_with_a_wrong_override_changes_nothing(reach_run: Path, tmp_path: Path) -> None:
    run = tmp_path / "run"
    shutil.copytree(reach_run, run)
    before = {p.relative_to(run): p.read_bytes() for p in run.rglob("*") if p.is_file()}
    last = run / "checkpoints" / "last.ckpt"
    with pytest.raises(ValueError, match=r"model: checkpoint .*'width': 16.*this run .*'width': 32"):
        train(compose_train([*TINY, "value=reach_1", f"output_dir={run}", f"ckpt_path={last}", "model.width=32",
                             "trainer.max_steps=20"]))
    after = {p.relative_to(run): p.read_bytes() for p in run.rglob("*") if p.is_file()}
    assert after == before


def test_a_resume_keeps_the_csv_history(tmp_path: Path) -> None:
    run = tmp_path / "run"
    cfg = compose_train([*TINY, "value=reach_1", f"output_dir={run}", "trainer.max_steps=12"])
    with open_dict(cfg):
        cfg.callbacks.stop = {"_target_": "train_configs.StopAt", "step": 7}
    train(cfg)
    first = (run / "csv" / "metrics.csv").read_text()
    train(compose_train([*TINY, "value=reach_1", f"output_dir={run}", "trainer.max_steps=12",
                         f"ckpt_path={run / 'checkpoints' / 'last.ckpt'}"]))
    assert (run / "csv" / "metrics.csv").read_text() == first, "the first segment is kept as it was"
    from neural_ras.neural.csv_history import read_history

    steps = [int(r["step"]) for r in read_history(run) if r.get("train/loss")]
    assert steps == list(range(12)), steps


def test_value_paper_checks_every_value_before_training_any(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match=r"value rclvf: .*value_settings\.horizon"):
        train(compose_train([*TINY, "value=paper", f"output_dir={tmp_path}", "trainer.max_steps=2"]))
    assert not any(tmp_path.rglob("*.ckpt"))
