"""The grid solver against an external reference: arrays solved by hj_reachability 0.7.0 (jax x64) and
shipped in tests/data (regenerate with scripts/make_reference_data.py; CI does not install
hj_reachability). With the same discrete scheme -- WENO5, TVD-RK3, CFL 0.75, float64, per-node
Lax-Friedrichs, ``min(V, r)`` / ``max(V, c)`` after every step -- both take the same steps, so they
agree to round-off (1e-13 measured, BENCHMARKS.md), not merely to the scheme's accuracy."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from neural_ras.grid.settings import SolverSettings
from neural_ras.grid.solver import solve_avoid_forever, solve_reach_tube
from neural_ras.problem import load_problem
from neural_ras.runtime import Runtime

DATA = Path(__file__).resolve().parent / "data"
MATCHING = SolverSettings(accuracy="very_high", dissipation="local", cfl=0.75, dtype="float64")
EAGER = Runtime(compile=False)


@pytest.mark.parametrize("case", ["di_reach", "di_disturbed_reach", "di_avoid_forever", "dubins_reach"])
def test_grid_solver_matches_hj_reachability(case):
    with np.load(DATA / f"hj_{case}.npz") as data:
        reference, times, meta = data["values"], data["times"], json.loads(str(data["meta"]))
    assert (reference < 0).any() and (reference > 0).any(), "the reference has a zero level inside the grid"
    problem = load_problem(meta["problem"], {"shape": meta["shape"]})
    states = problem.grid.states()
    if "target" in meta:
        r = problem.targets[meta["target"] - 1].target_function(states)
        vf = solve_reach_tube(problem.dynamics, problem.grid, r, horizon=meta["horizon"], frame_dt=meta["frame_dt"],
                              settings=MATCHING,
                              runtime=EAGER)
        rows = [int(np.argmin(np.abs(vf.times.numpy() - t))) for t in times]
        assert np.allclose(vf.times.numpy()[rows], times, atol=1e-12, rtol=0)
        ours = vf.values.numpy()[rows]
    else:
        c = problem.forever_obstacle.obstacle_function(states)
        vf = solve_avoid_forever(problem.dynamics, problem.grid, c, frame_dt=meta["frame_dt"], settings=MATCHING,
                              runtime=EAGER)
        assert vf.meta["converged_at"] == pytest.approx(meta["horizon"]), "converges where the reference was cut"
        ours = vf.values.numpy()
    assert ours.shape == reference.shape
    assert np.abs(ours - reference).max() < 1e-10
