"""What a tool writes, and when: a refused run (a rejected resume) writes nothing at all, Hydra's config and the
log file included; an accepted one writes them; every error is one line on stderr; each tool's --help and
overrides know only its own config groups; checks that used to come after a solve come before it."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from train_configs import compose_train

from neural_ras.configs import config_dir
from neural_ras.workflows.grid import run_grid
from neural_ras.workflows.train import train

TINY = ["problem=cart1d", "value=reach_1", "model.width=16", "model.depth=2", "sampler.batch_size=64",
        "validation.reference=none", "plot=false", "trainer.enable_progress_bar=false", "runtime.threads=1",
        "logger=csv", "trainer.log_every_n_steps=1", "trainer.val_check_interval=5"]
pytestmark = pytest.mark.usefixtures("one_thread")


def _tool(tool: str, *args: str, cwd: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "MPLBACKEND": "Agg", "OMP_NUM_THREADS": "1"}
    env.pop("HYDRA_FULL_ERROR", None)
    return subprocess.run([sys.executable, "-m", f"neural_ras.cli.{tool}", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=300)


def _files(folder: Path) -> dict[Path, bytes]:
    return {p.relative_to(folder): p.read_bytes() for p in folder.rglob("*") if p.is_file()}


def test_a_rejected_resume_writes_nothing_and_an_accepted_one_writes_its_config_and_log(tmp_path) -> None:
    run = tmp_path / "run"
    train(compose_train([*TINY, f"output_dir={run}", "trainer.max_steps=10"]))
    before = _files(run)
    last = run / "checkpoints" / "last.ckpt"
    res = _tool("train", *TINY, f"output_dir={run}", f"ckpt_path={last}", "model.width=32", "trainer.max_steps=20",
                cwd=tmp_path)
    assert res.returncode == 2, res.stderr[-2000:]
    (line,) = res.stderr.strip().splitlines()  # one line: no "Error executing job with overrides" before it
    assert line.startswith("neural-ras-train: error: a resume must continue the same run") and "nothing was " in line
    assert _files(run) == before, "no .hydra/*.yaml, no train.log, no byte changed"
    res = _tool("train", *TINY, f"output_dir={run}", f"ckpt_path={last}", "trainer.max_steps=12", cwd=tmp_path)
    assert res.returncode == 0, res.stderr[-2000:]
    assert {".hydra/config.yaml", ".hydra/hydra.yaml", ".hydra/overrides.yaml", "train.log"} <= {
        str(p) for p in _files(run)}
    assert "max_steps: 12" in (run / ".hydra" / "config.yaml").read_text()


def test_a_grid_check_that_came_after_solving_comes_first_on_one_line(tmp_path) -> None:
    out = tmp_path / "grid"
    res = _tool("grid", "problem=cart1d", "reach_avoid=true", "grid.shape=[41]", f"output_dir={out}", cwd=tmp_path)
    assert res.returncode == 2
    assert res.stderr.strip().splitlines() == [
        "neural-ras-grid: error: reach_avoid=true: problem 'cart1d' has no obstacle for a reach-avoid value"]
    assert not out.exists(), "refused before anything was solved or written"


def test_an_empty_value_list_is_refused(tmp_path) -> None:
    with initialize_config_dir(version_base="1.3", config_dir=str(config_dir())):
        cfg = compose("grid", overrides=["problem=cart1d", "values=[]", f"output_dir={tmp_path / 'out'}"])
    with pytest.raises(ValueError, match=r"values=\[\] names no value to solve"):
        run_grid(cfg)
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(("tool", "override"), [("grid", "+experiment=paper_di1_reach_1"), ("ras", "model=siren"),
                                                ("grid", "~trainer")])
def test_another_tools_config_group_is_refused(tool, override, monkeypatch, capsys) -> None:
    from neural_ras.cli import grid, ras

    monkeypatch.setattr("sys.argv", [f"neural-ras-{tool}", "problem=cart1d", override])
    with pytest.raises(SystemExit) as exc:
        (grid if tool == "grid" else ras).main()
    assert exc.value.code == 2
    group = override.lstrip("+~").split("=")[0]
    assert capsys.readouterr().err.splitlines() == [
        f"neural-ras-{tool}: error: {override}: neural-ras-{tool} has no config group {group!r} (a group of "
        "neural-ras-train); its groups: problem, solver, grid_overrides, paths"]


@pytest.mark.parametrize(("tool", "groups", "foreign"), [
    ("grid", ["problem", "solver", "grid_overrides", "paths"], ["experiment", "model", "trainer"]),
    ("train", ["problem", "experiment", "model", "trainer"], ["solver", "grid_overrides"]),
])
def test_help_lists_the_tools_own_config_groups(tool, groups, foreign, tmp_path) -> None:
    res = _tool(tool, "--help", cwd=tmp_path)
    assert res.returncode == 0, res.stderr[-2000:]
    listed = res.stdout.split("== Config groups (group=option) ==")[1].split("== Config")[0]
    names = [line.split(":")[0] for line in listed.strip().splitlines()]
    assert set(groups) <= set(names) and not set(foreign) & set(names), names
    assert res.stdout.startswith(f"neural-ras-{tool}: ") and f"neural-ras-{tool} problem=" in res.stdout


def test_a_vacuous_verification_leaves_no_folder_and_names_both_caps(tmp_path, capsys) -> None:
    from neural_ras.cli.verify import main as verify_main

    run = tmp_path / "rclvf"
    rclvf = ["value=rclvf", "value_settings.horizon=1", "value_settings.rclvf_offset=0",
             "value_settings.divergence_cap=2.2"]
    tiny = [a for a in TINY if not a.startswith("value=")]
    train(compose_train([*tiny, *rclvf, f"output_dir={run}", "trainer.max_steps=4"]))
    with pytest.raises(SystemExit) as exc:  # the cart's R-CLVF on 41 medium nodes sits at its cap everywhere
        verify_main([str(run), "grid_shape=[41]", "accuracy=medium", "plot=false", f"output_dir={tmp_path / 'v'}"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    line = lines[0]
    assert "the smaller of the reference's divergence_cap 100.0 and the network's value_settings.divergence_cap " \
           "2.2" in line and "vacuously" in line
    assert not (tmp_path / "v").exists(), "no empty output folder"
