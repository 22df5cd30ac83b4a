"""Repeated solves in one process: does a later call pay for what an earlier one did not (a hidden recompile)?

    python scripts/bench_repeat.py                          # four solves, the runtime of a call that names none
    python scripts/bench_repeat.py --threads 2 2 1 2        # four solves, each on its own thread count
    python scripts/bench_repeat.py --threads 1 2 --cold     # an empty compile cache first (a private folder)

Each call is ``solve_value(paper_di1, "reach_1")`` (401 x 401 nodes, 1 s, the default settings: WENO5,
TVD-RK3, ``compile="auto"``) in this one fresh process; ``--threads`` gives each call
``Runtime(threads=n)`` (``auto``: ``Runtime()``, torch's count as it is). A row is the call's wall seconds
and what its value's ``meta`` says it spent compiling and stepping; the table says whether every call after
the first took at most ``1.5x`` the fastest later call on the same thread count. Writes
``bench_results/repeat.json`` (``--out``).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import tempfile
import time
from datetime import datetime, timezone
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _commit() -> str:
    done = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True)
    return done.stdout.strip() or "unknown"


def later_ratio(rows: list[dict]) -> float:
    """The largest slowest / fastest wall time among the calls after the first that ran on the same thread
    count (a count's own first call may compile for it; one that later calls pay again is a hidden
    recompile)."""
    ratios = [1.0]
    for threads in {row["threads"] for row in rows}:
        walls = [row["wall_s"] for row in rows[1:] if row["threads"] == threads]
        if len(walls) > 1:
            ratios.append(max(walls) / min(walls))
    return max(ratios)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--threads", nargs="+", default=["auto"] * 4, help="each call's thread count, or auto")
    parser.add_argument("--cold", action="store_true", help="start with an empty compile cache (a private folder)")
    parser.add_argument("--shape", type=int, nargs=2, default=[401, 401], help="the grid")
    parser.add_argument("--out", type=Path, default=Path("bench_results/repeat.json"))
    args = parser.parse_args(argv)
    cache = tempfile.mkdtemp(prefix="inductor_") if args.cold else None
    start, load = time.perf_counter(), os.getloadavg()[0]
    from neural_ras.grid.settings import SolverSettings
    from neural_ras.ground_truth import solve_value
    from neural_ras.problem import load_problem
    from neural_ras.runtime import Runtime

    problem = load_problem("paper_di1", {"shape": args.shape})
    rows = []
    for asked in args.threads:
        runtime = Runtime(cache_dir=cache) if asked == "auto" else Runtime(threads=int(asked), cache_dir=cache)
        t = time.perf_counter()
        vf = solve_value(problem, "reach_1", SolverSettings(), runtime=runtime)
        meta = vf.meta
        rows.append({"threads_asked": asked, "threads": meta["threads"], "wall_s": time.perf_counter() - t,
                     "compile_s": meta["compile_seconds"], "step_s": meta["step_seconds"],
                     "compiled": meta["compiled"]})
    ratio = later_ratio(rows)
    print("| call | threads | wall s | compile s | step s | compiled |\n|---|---|---|---|---|---|")
    for k, row in enumerate(rows, start=1):
        print(f"| {k} | {row['threads']} ({row['threads_asked']}) | {row['wall_s']:.2f} | {row['compile_s']:.2f} | "
              f"{row['step_s']:.2f} | {row['compiled']} |")
    print(f"slowest / fastest later call on one thread count: {ratio:.2f} ({'ok' if ratio <= 1.5 else 'over 1.5'})")
    record = {"date": datetime.now(timezone.utc).isoformat(timespec="minutes"), "commit": _commit(),
              "machine": platform.processor() or platform.machine(), "cores": os.cpu_count(),
              "load_before": load, "cold": args.cold, "shape": args.shape, "rows": rows,
              "later_ratio": ratio, "process_s": time.perf_counter() - start}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(record, indent=1))


if __name__ == "__main__":
    main()
