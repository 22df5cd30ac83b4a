"""Regenerate the external reference arrays of tests/test_hj_reference.py from hj_reachability.

    pip install hj-reachability jax      # not in .[dev]: CI reads the arrays this script writes
    python scripts/make_reference_data.py [--out tests/data]

Each case is solved by hj_reachability with the scheme neural_ras matches exactly (WENO5, TVD-RK3,
CFL 0.75, float64, Lax-Friedrichs with per-node coefficients, ``min(V, r)`` / ``max(V, c)`` after
every step; see scripts/bench_grid.py) and written as ``<out>/hj_<case>.npz`` (compressed): the
frames ``values`` ``(F, *shape)`` at value times ``times`` ``(F,)`` (ascending, the last the latest),
the problem and grid shape, the frame spacing the solve went through, and the versions used.

Cases (51^2 double integrator, 25 x 25 x 16 Dubins car):

* ``di_reach``: problem 1's target, reach tube over 1 s, frames every 0.25 s (``t = -1, -0.5`` kept);
* ``di_disturbed_reach``: problem 3's target 2 under ``|d| <= 0.2``, 1 s, the same frames;
* ``di_avoid_forever``: problem 1's forever obstacle, run over the horizon neural_ras needs to converge,
  through its check intervals (hj_reachability has no convergence test of its own);
* ``dubins_reach``: ``paper_dubins_pi``'s target 1 (periodic heading), 1 s, frames every 0.5 s.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from neural_ras.grid.settings import SolverSettings
from neural_ras.grid.solver import solve_avoid_forever
from neural_ras.problem import Problem, load_problem
from neural_ras.runtime import Runtime

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_grid import _hj_solve, _import_hj  # the hj_reachability side of the benchmark

MATCHING = SolverSettings(accuracy="very_high", dissipation="local", cfl=0.75, dtype="float64")
EAGER = Runtime(compile=False)
"""neural_ras's settings that solve hj_reachability's discrete problem (tests/test_hj_reference.py uses them)."""

CASES: dict[str, dict] = {
    "di_reach": {"problem": "paper_di1", "shape": [51, 51], "target": 1, "horizon": 1.0, "frame_dt": 0.25,
                 "keep": [-1.0, -0.5]},
    "di_disturbed_reach": {"problem": "paper_di3", "shape": [51, 51], "target": 2, "horizon": 1.0, "frame_dt": 0.25,
                           "keep": [-1.0, -0.5]},
    "di_avoid_forever": {"problem": "paper_di1", "shape": [51, 51], "frame_dt": 0.1},
    "dubins_reach": {"problem": "paper_dubins_pi", "shape": [25, 25, 16], "target": 1, "horizon": 1.0,
                     "frame_dt": 0.5, "keep": [-1.0, -0.5]},
}


def case_problem(case: dict) -> Problem:
    """The case's problem on its grid (the Dubins grid keeps the problem's extent)."""
    return load_problem(case["problem"], {"shape": case["shape"]})


def _reach(hj, problem: Problem, case: dict) -> tuple[np.ndarray, np.ndarray]:
    """hj_reachability's reach tube of target ``case['target']``: the kept frames and their times."""
    r = problem.targets[case["target"] - 1].target_function(problem.grid.states()).numpy()
    count = round(case["horizon"] / case["frame_dt"])
    times = -np.linspace(0.0, case["horizon"], count + 1)  # 0, -dt, ..., -T: hj's order
    frames = _hj_solve(hj, problem, r, times, "min")()
    keep = [int(np.argmin(np.abs(times - t))) for t in case["keep"]]
    return frames[keep], times[keep]


def _avoid_forever(hj, problem: Problem, case: dict) -> tuple[np.ndarray, np.ndarray, float]:
    """hj_reachability's avoid value over the horizon (and check intervals) at which neural_ras's
    avoid-forever run converges: the last frame, its time 0, and that horizon."""
    c = problem.forever_obstacle.obstacle_function(problem.grid.states())
    ours = solve_avoid_forever(problem.dynamics, problem.grid, c, frame_dt=case["frame_dt"], settings=MATCHING,
                              runtime=EAGER)
    horizon = ours.meta["converged_at"]
    if horizon is None:
        raise SystemExit(f"neural_ras's avoid-forever run did not converge: {ours.meta}")
    count = round(horizon / ours.meta["check_interval"])
    frames = _hj_solve(hj, problem, c.numpy(), -np.linspace(0.0, horizon, count + 1), "max")()
    return frames[-1:], np.zeros(1), float(horizon)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parents[1] / "tests" / "data")
    args = parser.parse_args(argv)
    hj = _import_hj()
    import jax

    args.out.mkdir(parents=True, exist_ok=True)
    for name, case in CASES.items():
        problem = case_problem(case)
        if "target" in case:
            values, times = _reach(hj, problem, case)
            horizon = case["horizon"]
        else:
            values, times, horizon = _avoid_forever(hj, problem, case)
        order = np.argsort(times)
        meta = {**case, "horizon": horizon, "hj_reachability": hj.__version__, "jax": jax.__version__}
        path = args.out / f"hj_{name}.npz"
        np.savez_compressed(path, values=values[order], times=times[order], meta=json.dumps(meta))
        print(f"{path}: values {values.shape}, times {times[order].tolist()}, {path.stat().st_size} bytes")


if __name__ == "__main__":
    main()
