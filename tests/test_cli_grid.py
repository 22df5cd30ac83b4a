"""`neural-ras-grid`: the installed console script, run from an unrelated folder, writes readable files."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from neural_ras.grid.value_function import GridValueFunction

REPO = Path(__file__).resolve().parents[1]


def _run(args: list[str], cwd: Path) -> subprocess.CompletedProcess:
    exe = shutil.which("neural-ras-grid")
    cmd = [exe] if exe else [sys.executable, "-m", "neural_ras.cli.grid"]
    env = {**os.environ, "MPLBACKEND": "Agg"}
    return subprocess.run(cmd + args, cwd=cwd, env=env, capture_output=True, text=True, timeout=300)


def test_grid_cli_writes_every_value_with_its_metadata(tmp_path: Path) -> None:
    out = tmp_path / "out"
    res = _run(
        ["problem=paper_di2", "grid.shape=[41,41]", f"output_dir={out}", "solver.accuracy=high", "reach_avoid=true",
         "progress=false"],
        cwd=tmp_path,
    )
    assert res.returncode == 0, res.stderr[-3000:]
    expected = ["reach_1", "reach_2", "avoid_forever", "rclvf", "reach_avoid"]
    for name in expected:
        with np.load(out / f"{name}.npz") as data:
            values, times = data["values"], data["times"]
            meta = json.loads(str(data["meta"]))
            assert values.shape[1:] == (41, 41)
            assert values.shape[0] == times.shape[0]
            assert np.all(np.diff(times) > 0) or times.shape[0] == 1
            assert data["axis_0"].shape == (41,) and data["axis_1"].shape == (41,)
        for key in ("problem", "kind", "scheme", "seconds", "converged"):
            assert key in meta, (name, key)
        assert meta["problem"] == "paper_di2"
        assert meta["scheme"] == "weno3"
        assert (out / f"{name}.png").stat().st_size > 0
    with np.load(out / "reach_2.npz") as data:
        assert data["times"][0] == pytest.approx(-1.0) and data["times"][-1] == 0.0
    rclvf = GridValueFunction.load(out / "rclvf.npz")
    assert {"gamma", "a"} <= set(rclvf.meta)
    assert rclvf.meta["gamma"] == 0.2
    summary = json.loads((out / "summary.json").read_text())
    assert [row["name"] for row in summary["values"]] == expected
    for row in summary["values"]:  # compile and step seconds apart, as in each value's meta
        assert row["step_seconds"] > 0 and row["compile_seconds"] >= 0 and row["threads"] >= 1, row
        assert row["seconds"] >= row["compile_seconds"] + row["step_seconds"] + row["pack_seconds"] - 1e-9, row
    assert summary["step_seconds"] == pytest.approx(sum(row["step_seconds"] for row in summary["values"]))
    # the files hold exactly what the library solves in process with the same composed settings
    # (the R-CLVF, the slowest, is left out)
    from neural_ras.ground_truth import solve_value
    from neural_ras.problem import load_problem
    from neural_ras.workflows.common import instantiate_settings

    settings = instantiate_settings(_compose_grid(tmp_path, accuracy="high").solver, "solver")
    problem = load_problem("paper_di2", {"shape": [41, 41]})
    for name in ("reach_1", "reach_2", "avoid_forever", "reach_avoid"):
        direct, saved = solve_value(problem, name, settings), GridValueFunction.load(out / f"{name}.npz")
        assert np.array_equal(saved.values.numpy(), direct.values.numpy()), name
        assert np.array_equal(saved.times.numpy(), direct.times.numpy()), name


def test_grid_cli_refuses_bad_overrides_before_solving(tmp_path: Path) -> None:
    res = _run(["problem=paper_di1", "grid.shape=[41,41,41]", f"output_dir={tmp_path / 'x'}"], cwd=tmp_path)
    assert res.returncode != 0
    assert "same length" in res.stderr
    assert not (tmp_path / "x" / "reach_1.npz").exists()


def test_wheel_ships_the_configs(tmp_path: Path) -> None:
    res = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-w", str(tmp_path), str(REPO)],
        capture_output=True, text=True, timeout=300,
    )
    assert res.returncode == 0, res.stderr[-2000:]
    wheel = next(tmp_path.glob("neural_ras-*.whl"))
    names = set(zipfile.ZipFile(wheel).namelist())
    for cfg in ("grid.yaml", "problem/paper_di1.yaml", "problem/paper_dubins.yaml", "hydra/default.yaml"):
        assert f"neural_ras/conf/{cfg}" in names


def _compose_grid(tmp_path: Path, *overrides: str, accuracy: str = "low"):
    from hydra import compose, initialize_config_dir

    from neural_ras.configs import config_dir

    with initialize_config_dir(version_base="1.3", config_dir=str(config_dir())):
        return compose("grid", overrides=["problem=paper_di2", "grid.shape=[41,41]", f"solver.accuracy={accuracy}",
                                          f"output_dir={tmp_path}", "plot=false", "progress=false", *overrides])


def test_values_solves_exactly_the_named_values(tmp_path: Path) -> None:
    """``values=[reach_2]`` writes reach_2 alone, equal to the library's solve of that value."""
    from neural_ras.ground_truth import solve_value
    from neural_ras.problem import load_problem
    from neural_ras.workflows.common import instantiate_settings
    from neural_ras.workflows.grid import run_grid

    cfg = _compose_grid(tmp_path, "values=[reach_2]")
    paths = run_grid(cfg)
    assert list(paths) == ["reach_2"]
    assert sorted(p.name for p in tmp_path.glob("*.npz")) == ["reach_2.npz"]
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert [row["name"] for row in summary["values"]] == ["reach_2"]
    direct = solve_value(load_problem("paper_di2", {"shape": [41, 41]}), "reach_2",
                         instantiate_settings(cfg.solver, "solver"))
    saved = GridValueFunction.load(paths["reach_2"])
    assert np.array_equal(saved.values.numpy(), direct.values.numpy())
    assert np.array_equal(saved.times.numpy(), direct.times.numpy())


@pytest.mark.parametrize("name", ["reach_3", "avoid_1", "reach", "rclvf_2"])
def test_values_with_an_unknown_name_fails_before_solving(tmp_path: Path, name: str) -> None:
    from neural_ras.workflows.grid import run_grid

    with pytest.raises(ValueError, match=f"unknown value.*{name}"):
        run_grid(_compose_grid(tmp_path / "out", f"values=[reach_1,{name}]"))
    assert not (tmp_path / "out").exists()


def test_a_chained_value_reads_its_dependencies_from_valid_files_and_solves_stale_ones(tmp_path: Path) -> None:
    """``values=[chain_1]`` solves chain_1 and what it is chained to; asked again, it solves chain_1 alone and
    reads rclvf, finish and chain_2 from their files; with another chain margin (in the chained values'
    fingerprints, not the R-CLVF's) it reads rclvf and solves the chained ones again."""
    from hydra import compose, initialize_config_dir

    from neural_ras.configs import config_dir
    from neural_ras.workflows.grid import run_grid

    def run(cells: float) -> dict[str, bool]:
        overrides = ["problem=cart1d_disturbed", "grid.shape=[81]", f"solver.chain_margin_cells={cells}",
                     f"output_dir={tmp_path}", "plot=false", "progress=false", "values=[chain_1]"]
        with initialize_config_dir(version_base="1.3", config_dir=str(config_dir())):
            cfg = compose("grid", overrides=overrides)
        run_grid(cfg)
        return {row["name"]: row["reused"] for row in json.loads((tmp_path / "summary.json").read_text())["values"]}

    assert run(1.0) == {"rclvf": False, "finish": False, "chain_2": False, "chain_1": False}
    written = {name: (tmp_path / f"{name}.npz").stat().st_mtime_ns for name in ("rclvf", "finish", "chain_2")}
    assert run(1.0) == {"rclvf": True, "finish": True, "chain_2": True, "chain_1": False}
    assert {name: (tmp_path / f"{name}.npz").stat().st_mtime_ns for name in written} == written
    assert run(2.0) == {"rclvf": True, "finish": False, "chain_2": False, "chain_1": False}
    assert GridValueFunction.load(tmp_path / "finish.npz").meta["chain_margin_cells"] == 2.0
