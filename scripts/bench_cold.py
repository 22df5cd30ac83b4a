"""One-shot timings as a new user meets them: each case in a fresh process, the inductor cache emptied before
the cold cases (a private cache folder under ``--work``, never the user's), hj_reachability in the same run.

    python scripts/bench_cold.py                   # every case at the configs' sizes (about 15-30 min)
    python scripts/bench_cold.py --small           # the same cases on small grids: a check of the script
    python scripts/bench_cold.py --cases di_reach_cold di_reach_warm hj_di_reach

Cases (the goals of "Fast on a fresh machine"):

* ``di_reach_cold``: ``solve_value(paper_di1, "reach_1")`` (401^2, default settings) in a fresh process
  with an empty cache; ``di_reach_warm``: the same in a second process on the cache the first left.
* ``hj_di_reach``: hj_reachability on the same target, grid, frames and horizon in a fresh process:
  first call (compile + run) and second call (run); WENO5, TVD-RK3, CFL 0.75, x64 as in bench_grid.py.
* ``grid_cli_cold``: ``neural-ras-grid problem=paper_di1`` (all three values, figures) with an empty cache.
* ``dubins_reach_2_cold``: ``neural-ras-grid problem=paper_dubins_pi values=[reach_2]`` with an empty
  cache; ``hj_dubins_reach_2``: hj_reachability on that target (113 x 113 x 51, 8 s, frames 0.1 s).
* ``ras_busy``: ``neural-ras-ras problem=paper_di1`` on ``grid_cli_cold``'s values with one busy process
  beside it (started 60 s before, so the load average shows it), with the chosen threads and with
  ``runtime.threads=2``; the time is report.json's ``propagation_seconds``.

Writes ``bench_results/cold.json`` (``--out``) and prints a table; the load average before each case is kept.
The warm step time of the solver (the last goal) is scripts/bench_grid.py's.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys
import time
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from neural_ras.io import write_json_atomic

ROOT = Path(__file__).resolve().parents[1]
DUBINS = "paper_dubins_pi"
SMALL = {"paper_di1": "[101,101]", DUBINS: "[31,31,21]", "candidates": "[101,101]"}
CASES = ("di_reach_cold", "di_reach_warm", "hj_di_reach", "grid_cli_cold", "dubins_reach_2_cold", "hj_dubins_reach_2",
         "ras_busy")


def _shape(small: bool, key: str) -> list[int] | None:
    return json.loads(SMALL[key]) if small else None


def single_ours(problem_name: str, name: str, small: bool) -> dict[str, Any]:
    """In this (fresh) process: solve one value with the default settings; seconds and the value's meta."""
    start = time.perf_counter()
    from neural_ras.grid.settings import SolverSettings
    from neural_ras.ground_truth import solve_value
    from neural_ras.problem import load_problem

    shape = _shape(small, problem_name)
    problem = load_problem(problem_name, {"shape": shape} if shape else None)
    solve_start = time.perf_counter()
    vf = solve_value(problem, name, SolverSettings())
    meta = vf.meta
    keys = ("compiled", "compile_seconds", "step_seconds", "pack_seconds", "threads", "steps", "compile_decision")
    return {"solve_s": time.perf_counter() - solve_start, "import_s": solve_start - start,
            "grid": list(problem.grid.shape), **{k: meta.get(k) for k in keys}}


def single_hj(problem_name: str, index: int, small: bool) -> dict[str, Any]:
    """In this (fresh) process: hj_reachability's first call (compile + run) and second call on target ``index``."""
    sys.path.insert(0, str(ROOT / "scripts"))
    import numpy as np
    from bench_grid import _hj_solve, _import_hj

    from neural_ras.grid.runs import frame_taus
    from neural_ras.problem import load_problem

    start = time.perf_counter()
    hj = _import_hj()
    shape = _shape(small, problem_name)
    problem = load_problem(problem_name, {"shape": shape} if shape else None)
    initial = problem.targets[index - 1].target_function(problem.grid.states()).numpy()
    times = -np.array(frame_taus(problem.reach_horizon(index), problem.frame_dt))
    run = _hj_solve(hj, problem, initial, times, "min")
    first = time.perf_counter()
    run()
    second = time.perf_counter()
    run()
    return {"first_s": second - first, "run_s": time.perf_counter() - second, "import_s": first - start,
            "grid": list(problem.grid.shape), "frames": len(times)}


def _env(work: Path) -> dict[str, str]:
    return {**os.environ, "TORCHINDUCTOR_CACHE_DIR": str(work / "inductor"), "MPLBACKEND": "Agg"}


def _clear_cache(work: Path) -> None:
    shutil.rmtree(work / "inductor", ignore_errors=True)


def _run(cmd: list[str], work: Path) -> tuple[float, str]:
    start = time.perf_counter()
    done = subprocess.run(cmd, cwd=work, env=_env(work), capture_output=True, text=True)
    wall = time.perf_counter() - start
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed ({done.returncode}):\n{done.stderr[-4000:]}")
    return wall, done.stdout


def _single(args: list[str], work: Path) -> dict[str, Any]:
    wall, out = _run([sys.executable, __file__, "--single", *args], work)
    return {"process_s": wall, **json.loads(out.strip().splitlines()[-1])}


def _tool(tool: str, overrides: list[str], work: Path) -> float:
    return _run([sys.executable, "-m", f"neural_ras.cli.{tool}", *overrides], work)[0]


def _grid_cli(problem: str, out: Path, extra: list[str], small: bool, work: Path) -> dict[str, Any]:
    shape = [f"grid.shape={SMALL[problem]}"] if small else []
    wall = _tool("grid", [f"problem={problem}", f"output_dir={out}", "progress=false", *shape, *extra], work)
    summary = json.loads((out / "summary.json").read_text())
    return {"process_s": wall, "compile_s": summary["compile_seconds"], "step_s": summary["step_seconds"],
            "values": summary["values"]}


def _ras_busy(work: Path, small: bool) -> dict[str, Any]:
    """neural-ras-ras on grid_cli_cold's values beside one busy process: chosen threads, then runtime.threads=2."""
    grid_dir = work / "grid" / "paper_di1"
    if not (grid_dir / "summary.json").is_file():
        _grid_cli("paper_di1", grid_dir, [], small, work)
    shape = [f"grid.shape={SMALL['paper_di1']}", f"candidates.shape={SMALL['candidates']}"] if small else []
    busy = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        time.sleep(60)
        out: dict[str, Any] = {"busy_processes": 1}
        for label, threads in (("chosen", []), ("two_threads", ["runtime.threads=2"])):
            folder = work / "ras" / label
            wall = _tool("ras", ["problem=paper_di1", f"grid_dir={grid_dir}", f"output_dir={folder}", "plot=false",
                                 *shape, *threads], work)
            report = json.loads((folder / "report.json").read_text())
            out[label] = {"process_s": wall, "propagation_s": report["propagation_seconds"],
                          "accepted": report["accepted"]}
    finally:
        busy.kill()
    return out


def run_case(case: str, work: Path, small: bool) -> dict[str, Any]:
    flag = ["--small"] if small else []
    if case == "di_reach_cold":
        _clear_cache(work)
    if case in ("di_reach_cold", "di_reach_warm"):
        return _single(["ours", "paper_di1", "reach_1", *flag], work)
    if case == "hj_di_reach":
        return _single(["hj", "paper_di1", "1", *flag], work)
    if case == "grid_cli_cold":
        _clear_cache(work)
        return _grid_cli("paper_di1", work / "grid" / "paper_di1", [], small, work)
    if case == "dubins_reach_2_cold":
        _clear_cache(work)
        return _grid_cli(DUBINS, work / "grid" / DUBINS, ["values=[reach_2]"], small, work)
    if case == "hj_dubins_reach_2":
        return _single(["hj", DUBINS, "2", *flag], work)
    return _ras_busy(work, small)


def _seconds(row: dict[str, Any]) -> str:
    res = row["result"]
    if "chosen" in res:
        chosen, two = res["chosen"]["propagation_s"], res["two_threads"]["propagation_s"]
        return f"propagation {chosen:.2f} s (runtime.threads=2: {two:.2f} s)"
    if "first_s" in res:
        return f"first call {res['first_s']:.2f} s, run {res['run_s']:.2f} s, process {res['process_s']:.1f} s"
    if "solve_s" in res:
        return (f"solve {res['solve_s']:.2f} s (compile {res['compile_seconds']:.2f}, steps {res['step_seconds']:.2f},"
                f" pack {res['pack_seconds']:.2f}), process {res['process_s']:.1f} s")
    return f"process {res['process_s']:.1f} s (compile {res['compile_s']:.2f}, steps {res['step_s']:.2f})"


def goals(rows: dict[str, dict[str, Any]]) -> list[tuple[str, str, str]]:
    """``(goal, measured, target)`` for each goal whose cases ran."""
    out = []
    hj_di, hj_dubins = rows.get("hj_di_reach"), rows.get("hj_dubins_reach_2")
    for case, factor in (("di_reach_cold", 1.0), ("di_reach_warm", 0.5)):
        if case in rows and hj_di:
            ratio = rows[case]["solve_s"] / hj_di["first_s"]
            out.append((f"{case}: solve / hj first call", f"{ratio:.2f}x", f"<= {factor}x"))
    if "grid_cli_cold" in rows:
        out.append(("grid_cli_cold: whole CLI", f"{rows['grid_cli_cold']['process_s']:.1f} s", "<= 60 s"))
    if "dubins_reach_2_cold" in rows and hj_dubins:
        ours = rows["dubins_reach_2_cold"]
        solve = sum(v["seconds"] for v in ours["values"])
        out.append(("dubins_reach_2_cold: solve / hj first call", f"{solve / hj_dubins['first_s']:.2f}x", "<= 1.0x"))
        out.append(("dubins_reach_2_cold: CLI / hj process", f"{ours['process_s'] / hj_dubins['process_s']:.2f}x", "-"))
    if "ras_busy" in rows:
        out.append(("ras_busy: propagation", f"{rows['ras_busy']['chosen']['propagation_s']:.2f} s", "<= 3 s"))
    return out


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--cases", nargs="+", default=list(CASES), choices=CASES)
    parser.add_argument("--small", action="store_true", help="small grids (a quick check of the script)")
    parser.add_argument("--work", type=Path, default=Path("bench_results/cold_work"))
    parser.add_argument("--out", type=Path, default=Path("bench_results/cold.json"))
    parser.add_argument("--single", nargs="+", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.single:
        kind, problem, which = args.single[:3]
        fn = single_ours if kind == "ours" else single_hj
        print(json.dumps(fn(problem, which if kind == "ours" else int(which), args.small)))
        return
    work = args.work.resolve()
    work.mkdir(parents=True, exist_ok=True)
    rows = []
    for case in args.cases:
        load = os.getloadavg()[0]
        row = {"case": case, "load_average_1min": load, "result": run_case(case, work, args.small)}
        rows.append(row)
        print(f"{case:<20} load {load:5.2f}  {_seconds(row)}", flush=True)
    targets = goals({row["case"]: row["result"] for row in rows})
    print()
    for goal, measured, target in targets:
        print(f"{goal:<45} {measured:>9}   goal {target}")
    result = {
        "date": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "machine": {"platform": platform.platform(), "cpus": os.cpu_count()},
        "small": args.small,
        "cases": rows,
        "goals": [{"goal": g, "measured": m, "target": t} for g, m, t in targets],
    }
    write_json_atomic(args.out, result)
    print(f"\nwrote {args.out}")


if __name__ == "__main__":
    main()
