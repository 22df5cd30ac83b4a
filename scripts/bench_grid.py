"""Benchmark the neural_ras grid solver against hj_reachability, side by side in one run.

Both use WENO5, TVD-RK3, CFL 0.75 and float64 (jax x64). hj_reachability's default
``global_lax_friedrichs`` evaluates ``partial_max_magnitudes`` per node (its "global" is only over the
gradient box), which for control-affine dynamics is neural_ras's ``dissipation="local"``; that is
what neural_ras uses here so that both solve the same discrete problem. Reach tubes use
``min(V, r)`` after every step on both sides (hj's ``value_postprocessor``).

Cases: double integrator reach tube over 1 s (problem 1's target) at 201^2 and 401^2; double
integrator avoid-forever (problem 1's obstacle) at 201^2, where hj_reachability is run over the
horizon neural_ras needed to converge, through the same check intervals; Dubins target-2 reach over
8 s at 71 x 71 x 51 on [-5, 5]^2 x [-pi, pi).

For each case: wall time of the first call (with compilation) and the best of ``--repeats`` warm
calls on both sides, the warm ratio ours/theirs, max |dV| on nodes with |V| < 0.1 (all frames), and
both zero-sublevel volumes at the earliest frame.

    python scripts/bench_grid.py [--threads 2] [--repeats 2] [--cases di_reach_201 ...] [--out bench_results/grid.json]
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import time
from collections.abc import Callable
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np
import torch

from neural_ras.domain import Grid
from neural_ras.grid.settings import SolverSettings
from neural_ras.grid.solver import solve_avoid_forever, solve_reach_tube
from neural_ras.io import write_json_atomic
from neural_ras.problem import Problem, load_problem
from neural_ras.runtime import Runtime


def _import_hj() -> Any:
    import jax

    jax.config.update("jax_enable_x64", True)
    import hj_reachability as hj

    return hj


@dataclass
class Case:
    name: str
    description: str
    problem: Problem
    kind: str  # "reach" or "avoid_forever"
    set_index: int  # target index for reach (1-based); unused for avoid_forever
    horizon: float
    frame_dt: float


def _cases() -> dict[str, Callable[[], Case]]:
    pi = math.pi
    dubins_grid = {"lo": [-5.0, -5.0, -pi], "hi": [5.0, 5.0, pi], "shape": [71, 71, 51]}
    return {
        "di_reach_201": lambda: Case(
            "di_reach_201",
            "double integrator reach 1 s, 201^2",
            load_problem("paper_di1", {"shape": [201, 201]}),
            "reach",
            1,
            1.0,
            0.01,
        ),
        "di_reach_401": lambda: Case(
            "di_reach_401", "double integrator reach 1 s, 401^2", load_problem("paper_di1"), "reach", 1, 1.0, 0.01
        ),
        "di_avoid_forever_201": lambda: Case(
            "di_avoid_forever_201",
            "double integrator avoid forever, 201^2",
            load_problem("paper_di1", {"shape": [201, 201]}),
            "avoid_forever",
            0,
            math.inf,
            0.01,
        ),
        "dubins_reach_71": lambda: Case(
            "dubins_reach_71",
            "Dubins target-2 reach 8 s, 71x71x51",
            load_problem("paper_dubins", dubins_grid),
            "reach",
            2,
            8.0,
            0.1,
        ),
    }


# ---- hj_reachability side ---------------------------------------------------------------------


def _hj_dynamics(hj: Any, problem: Problem) -> Any:
    """The problem's dynamics as an hj_reachability ControlAndDisturbanceAffineDynamics."""
    import jax.numpy as jnp

    dyn = problem.dynamics
    system = problem.system["system"]
    u_box = hj.sets.Box(jnp.array(dyn.control_lo), jnp.array(dyn.control_hi))
    k = max(dyn.disturbance_dim, 1)
    d_lo = jnp.array(dyn.disturbance_lo) if dyn.disturbance_dim else jnp.zeros(1)
    d_hi = jnp.array(dyn.disturbance_hi) if dyn.disturbance_dim else jnp.zeros(1)
    d_box = hj.sets.Box(d_lo, d_hi)

    if system == "double_integrator":

        class DoubleIntegrator(hj.ControlAndDisturbanceAffineDynamics):
            def open_loop_dynamics(self, x, t):
                return jnp.array([x[1], 0.0])

            def control_jacobian(self, x, t):
                return jnp.array([[0.0], [1.0]])

            def disturbance_jacobian(self, x, t):
                return jnp.array([[1.0], [0.0]]) if dyn.disturbance_dim else jnp.zeros((2, k))

        return DoubleIntegrator("min", "max", u_box, d_box)
    if system == "dubins3d":
        speed = dyn.speed

        class Dubins(hj.ControlAndDisturbanceAffineDynamics):
            def open_loop_dynamics(self, x, t):
                return jnp.array([speed * jnp.cos(x[2]), speed * jnp.sin(x[2]), 0.0])

            def control_jacobian(self, x, t):
                return jnp.array([[0.0], [0.0], [1.0]])

            def disturbance_jacobian(self, x, t):
                return jnp.array([[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]]) if dyn.disturbance_dim else jnp.zeros((3, k))

        return Dubins("min", "max", u_box, d_box)
    raise ValueError(f"no hj_reachability model for system {system!r}")


def _hj_solve(hj: Any, problem: Problem, initial: np.ndarray, times: np.ndarray, postprocess: str) -> Callable:
    import jax.numpy as jnp

    grid = problem.grid
    hj_grid = hj.Grid.from_lattice_parameters_and_boundary_conditions(
        hj.sets.Box(jnp.array(grid.lo), jnp.array(grid.hi)), grid.shape, periodic_dims=tuple(grid.periodic_dims)
    )
    floor = jnp.array(initial)
    post = (lambda t, v: jnp.minimum(v, floor)) if postprocess == "min" else (lambda t, v: jnp.maximum(v, floor))
    settings = hj.SolverSettings.with_accuracy("very_high", value_postprocessor=post)
    dynamics = _hj_dynamics(hj, problem)
    jt = jnp.array(times)

    def run() -> np.ndarray:
        return np.asarray(hj.solve(settings, dynamics, hj_grid, jt, floor, progress_bar=False).block_until_ready())

    return run


# ---- runs -------------------------------------------------------------------------------------


def _timed(fn: Callable[[], Any]) -> tuple[float, Any]:
    start = time.perf_counter()
    out = fn()
    return time.perf_counter() - start, out


def run_case(case: Case, hj: Any, repeats: int) -> dict[str, Any]:
    problem = case.problem
    grid: Grid = problem.grid
    states = grid.states()
    settings = SolverSettings(accuracy="very_high", dissipation="local", cfl=0.75, dtype="float64")
    runtime = Runtime(compile=True)  # the warm steps this benchmark times are the compiled ones
    if case.kind == "reach":
        field = problem.targets[case.set_index - 1].target_function(states)

        def ours():
            return solve_reach_tube(problem.dynamics, grid, field, horizon=case.horizon, frame_dt=case.frame_dt,
                settings=settings, runtime=runtime)

    else:
        field = problem.forever_obstacle.obstacle_function(states)

        def ours():
            return solve_avoid_forever(problem.dynamics, grid, field, frame_dt=case.frame_dt, settings=settings,
                                       runtime=runtime)

    ours_first, vf = _timed(ours)
    if case.kind == "reach":
        taus = -vf.times.numpy()[::-1].copy()  # 0, frame_dt, ..., T
        post = "min"
    else:
        horizon = vf.meta["converged_at"] or settings.max_horizon
        count = round(horizon / vf.meta["check_interval"])
        taus = np.linspace(0.0, horizon, count + 1)
        post = "max"
    theirs = _hj_solve(hj, problem, field.numpy(), -taus, post)
    hj_first, hj_values = _timed(theirs)
    ours_warm, hj_warm = [], []
    for _ in range(repeats):
        ours_warm.append(_timed(ours)[0])
        hj_warm.append(_timed(theirs)[0])
    ours_best, hj_best = min(ours_warm), min(hj_warm)
    if case.kind == "reach":
        our_frames = vf.values.numpy()[::-1]  # ascending time-to-go, like hj's output
    else:
        our_frames = vf.values.numpy()
        hj_values = hj_values[-1:]
    near = np.abs(hj_values) < 0.1
    dv = float(np.abs(our_frames - hj_values)[near].max()) if near.any() else float("nan")
    cell = grid.cell_volume
    return {
        "case": case.name,
        "description": case.description,
        "grid": list(grid.shape),
        "horizon": float(taus[-1]),
        "frames": len(taus) if case.kind == "reach" else 1,
        "steps": vf.meta["steps"],
        "converged_at": vf.meta.get("converged_at"),
        "ours_first_s": ours_first,
        "ours_warm_s": ours_best,
        "ours_compile_s": max(ours_first - ours_best, 0.0),
        "hj_first_s": hj_first,
        "hj_warm_s": hj_best,
        "hj_compile_s": max(hj_first - hj_best, 0.0),
        "ratio": ours_best / hj_best,
        "max_abs_dv_near_zero": dv,
        "ours_volume": float((our_frames[-1] <= 0).sum() * cell),
        "hj_volume": float((hj_values[-1] <= 0).sum() * cell),
        "compiled": vf.meta["compiled"],
    }


def _table(rows: list[dict[str, Any]]) -> str:
    head = (
        f"{'case':<22} {'grid':<12} {'steps':>6} {'ours s':>8} {'hj s':>8} {'ratio':>6} "
        f"{'ours cmp':>8} {'hj cmp':>7} {'max|dV|':>9} {'vol ours':>9} {'vol hj':>9}"
    )
    lines = [head, "-" * len(head)]
    for r in rows:
        lines.append(
            f"{r['case']:<22} {'x'.join(map(str, r['grid'])):<12} {r['steps']:>6} {r['ours_warm_s']:>8.2f} "
            f"{r['hj_warm_s']:>8.2f} {r['ratio']:>6.2f} {r['ours_compile_s']:>8.2f} {r['hj_compile_s']:>7.2f} "
            f"{r['max_abs_dv_near_zero']:>9.2e} {r['ours_volume']:>9.4f} {r['hj_volume']:>9.4f}"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    cases = _cases()
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--threads", type=int, default=2, help="torch intra-op threads (the machine has 2 cores)")
    parser.add_argument("--repeats", type=int, default=2, help="warm repeats per side (best is reported)")
    parser.add_argument("--cases", nargs="+", default=list(cases), choices=list(cases))
    parser.add_argument("--out", type=Path, default=Path("bench_results/grid.json"))
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    hj = _import_hj()
    rows = []
    for name in args.cases:
        row = run_case(cases[name](), hj, args.repeats)
        rows.append(row)
        print(_table([row]).splitlines()[-1], flush=True)
    print()
    print(_table(rows))
    result = {
        "date": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "machine": {"platform": platform.platform(), "cpus": os.cpu_count(), "torch_threads": args.threads},
        "torch": torch.__version__,
        "settings": "WENO5, TVD-RK3, CFL 0.75, float64; neural_ras dissipation=local (= hj global_lax_friedrichs)",
        "cases": rows,
    }
    write_json_atomic(args.out, result)
    print(f"\nwrote {args.out}")


if __name__ == "__main__":
    main()
