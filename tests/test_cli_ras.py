"""neural-ras-ras on a tiny grid: readable files with the required fields; bad inputs fail clearly."""

import json

import numpy as np
import pytest
from hydra import compose, initialize_config_dir
from hydra.errors import ConfigCompositionException

from neural_ras.configs import config_dir
from neural_ras.grid.value_function import GridValueFunction
from neural_ras.workflows.ras import run_ras


def _cfg(tmp_path, *overrides):
    with initialize_config_dir(version_base="1.3", config_dir=str(config_dir())):
        return compose(
            config_name="ras",
            overrides=[
                "problem=paper_di1",
                "grid.shape=[31,31]",
                "solver.accuracy=medium",
                f"grid_dir={tmp_path}/grid",
                f"output_dir={tmp_path}/ras",
                *overrides,
            ],
        )


def test_cli_writes_ras_npz_report_and_figure(tmp_path):
    report = run_ras(_cfg(tmp_path, "robustness.seeds=1"))
    out = tmp_path / "ras"
    assert sorted(p.name for p in (tmp_path / "grid").glob("*.npz")) == [
        "avoid_forever.npz",
        "rclvf.npz",
        "reach_1.npz",
    ]
    data = np.load(out / "ras.npz")
    assert data["states"].shape == (31 * 31, 2)
    assert data["accepted"].dtype == bool and data["reason"].shape == (31 * 31,)
    assert list(data["reason_names"])[:2] == ["ACCEPTED", "EMPTY_ACS"]
    saved = json.loads((out / "report.json").read_text())
    for key in ("candidates", "accepted", "accepted_area", "iterations", "propagation_seconds", "reasons", "settings"):
        assert key in saved, key
    assert saved["candidates"] == 961 and saved["accepted"] == int(data["accepted"].sum())
    assert abs(saved["accepted_area"] - saved["accepted"] * (4 / 30) ** 2) < 1e-9
    assert sum(saved["reasons"].values()) == 961
    assert saved["trajectories"]["paper_success"]["paper_expected"] == "success"
    assert saved["trajectories"]["paper_success"]["reason"] == "ACCEPTED"
    assert saved["accepted"] > 0
    assert "robustness" in saved and saved == json.loads(json.dumps(report))
    assert (out / "ras.png").stat().st_size > 1000
    again = run_ras(_cfg(tmp_path, "plot=false"))
    assert again["accepted"] == saved["accepted"]
    # a second run reads the saved values rather than solving them again: a reach value raised by 10
    # everywhere (no state can reach the target) leaves nothing to accept
    path = tmp_path / "grid" / "reach_1.npz"
    raised = GridValueFunction.load(path)
    GridValueFunction(raised.grid, raised.values + 10.0, raised.times, raised.kind, raised.meta).save(path)
    blocked = run_ras(_cfg(tmp_path, "plot=false"))
    assert blocked["accepted"] == 0 and blocked["trajectories"]["paper_success"]["reason"] == "EMPTY_ACS"


def test_cli_rejects_unknown_value_source_and_mismatched_grid(tmp_path):
    with pytest.raises(ValueError, match="source='bogus' is not available"):
        run_ras(_cfg(tmp_path, "source=bogus"))
    run_ras(_cfg(tmp_path, "plot=false"))
    with pytest.raises(ValueError, match=r"grid\.shape: file \[31, 31\], expected \[21, 21\]"):
        run_ras(_cfg(tmp_path, "grid.shape=[21,21]", "plot=false"))
    with pytest.raises(ValueError, match=r"ras: .*unexpected keyword argument 'bogus'"):
        run_ras(_cfg(tmp_path, "+ras.bogus=1"))
    with pytest.raises(ValueError, match=r"ras: PropagationSettings\.substeps must be an integer >= 1"):
        run_ras(_cfg(tmp_path, "ras.substeps=0"))
    with pytest.raises(ConfigCompositionException, match=r"ras\.substeps=2\.5"):  # the schema's type: an integer
        _cfg(tmp_path, "ras.substeps=2.5")
