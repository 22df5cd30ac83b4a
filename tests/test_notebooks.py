"""The comparison notebooks run top to bottom in quick mode (as scripts) and write their figures."""

from __future__ import annotations

import os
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
    if notebook == "dubins.py" and "I_M is empty" in res.stdout:
        # quick mode's 30-step Dubins networks (or its 25x25x15 grid) have no I_M: the notebook must say so
        # and skip the RAS section rather than certify with an unsound level
        figures = [name for name in figures if not name.endswith("_ras")]
    else:
        assert '"certified"' in res.stdout and '"grid_removed"' in res.stdout
    for name in figures:
        assert (tmp_path / f"{name}.png").stat().st_size > 0, name
