"""The comparison notebooks run top to bottom in quick mode (as scripts) and write their figures."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

NOTEBOOKS = Path(__file__).resolve().parents[1] / "notebooks"


@pytest.mark.parametrize(
    "notebook, figures",
    [
        ("double_integrator.py", ["di1_reach_1", "di1_avoid_forever", "di1_rclvf", "di1_ras"]),
        ("dubins.py", ["dubins_reach_1", "dubins_reach_2", "dubins_avoid_forever", "dubins_rclvf", "dubins_ras"]),
    ],
)
def test_notebook_runs_in_quick_mode(notebook: str, figures: list[str], tmp_path: Path) -> None:
    env = {**os.environ, "NEURAL_RAS_QUICK": "1", "NEURAL_RAS_FIGURES": str(tmp_path), "MPLBACKEND": "Agg"}
    env.pop("NEURAL_RAS_RUNS", None)
    res = subprocess.run(
        [sys.executable, str(NOTEBOOKS / notebook)], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600
    )
    assert res.returncode == 0, res.stderr[-4000:]
    if "I_M is empty" in res.stdout:
        # a grid too coarse for the R-CLVF has no I_M: the notebook must say so and skip the RAS section
        # rather than certify with an unsound level
        assert notebook == "dubins.py" and not (tmp_path / "dubins_ras.png").exists()
        figures = [name for name in figures if not name.endswith("_ras")]
    for name in figures:
        assert (tmp_path / f"{name}.png").stat().st_size > 0, name
    if "I_M is empty" not in res.stdout:
        certified = int(re.findall(r'"certified": (\d+)', res.stdout)[-1])
        level = float(re.findall(r'"grid_im_level": ([-+.e0-9]+)', res.stdout)[-1])
        assert level < 0.99 * 100.0, "an I_M level at the R-CLVF's divergence cap is no I_M"
        assert certified > 0, "the notebook certifies a non-empty RAS set"
