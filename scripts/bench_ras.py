"""Wall time of Algorithm 1 (value functions already computed and loaded) on the paper's sizes.

    python scripts/bench_ras.py                                   # values from outputs/grid/<problem>
    python scripts/bench_ras.py --values-root /tmp/grid --threads 1 2 --problems paper_di1

Each (problem, threads) runs in a fresh subprocess so its peak memory (ru_maxrss) is its own. Wall
seconds (the speedup uses them) and the process's CPU seconds are both reported, with the 1-minute
load average at the start and the end of the run: on a shared machine the wall time of a run depends
on what else is running. ``result_digest`` hashes every candidate's removal reason and time, so two
code versions that must give the same result can be compared by it. The values are
``<values-root>/<problem>/<name>.npz`` as written by ``neural-ras-grid`` (the problem's grid is
taken from the files). Candidates: the DI problems on 401 x 401 states, Dubins on 71 x 71 x 51 (the
problems' candidate grids). Prints a table next to the paper's MATLAB times and writes
``bench_results/ras.json``.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import platform
import resource
import subprocess
import sys
import time
from pathlib import Path

from neural_ras.io import write_json_atomic

PAPER = {
    "paper_di1": {"seconds": 39.13, "iterations": 144},
    "paper_di2": {"seconds": 149.40, "iterations": 580},
    "paper_di3": {"seconds": 153.34, "iterations": 235},
    "paper_dubins": {"seconds": 189.78, "iterations": 132},
    "paper_dubins_pi": {"seconds": 189.78, "iterations": 132},  # the paper's Dubins figure used the code's |u| <= pi
}


def run_one(problem_name: str, values_root: Path, threads: int, sampling: str, dtype: str) -> dict:
    """Load the values, run Algorithm 1 once; returns the measurements (run in a subprocess)."""
    import torch

    torch.set_num_threads(threads)
    from neural_ras.acs import ACSSettings
    from neural_ras.grid.value_function import GridValueFunction
    from neural_ras.problem import load_problem
    from neural_ras.propagation import PropagationSettings, propagate
    from neural_ras.propagation.modes import PaperMode

    folder = values_root / problem_name
    probe = load_problem(problem_name)
    names = PaperMode(probe).value_names()
    missing = [n for n in names if not (folder / f"{n}.npz").is_file()]
    if missing:
        raise SystemExit(f"{folder} lacks {missing}; run: neural-ras-grid problem={problem_name} output_dir={folder}")
    torch_dtype = {"float64": torch.float64, "float32": torch.float32}[dtype]
    values = {n: GridValueFunction.load(folder / f"{n}.npz", dtype=torch_dtype) for n in names}
    grid = values[names[0]].grid
    problem = load_problem(problem_name, {"lo": list(grid.lo), "hi": list(grid.hi), "shape": list(grid.shape)})
    candidates = problem.candidate_grid()
    states = candidates.states(torch.float64).reshape(-1, problem.dynamics.state_dim)
    # float32 cannot resolve the float64 default slack of closed half-spaces (1e-9).
    acs = ACSSettings(closed_tol=1e-5) if dtype == "float32" else ACSSettings()
    settings = PropagationSettings(mode="paper", sampling=sampling, dtype=dtype, acs=acs)
    load_start = os.getloadavg()[0]
    start, cpu_start = time.perf_counter(), time.process_time()
    result = propagate(problem, values, states, settings=settings)
    total, cpu = time.perf_counter() - start, time.process_time() - cpu_start
    digest = hashlib.sha256(result.reasons.numpy().tobytes() + result.removal_times.numpy().tobytes()).hexdigest()
    return {
        "problem": problem_name,
        "candidates": int(states.shape[0]),
        "candidate_shape": list(candidates.shape),
        "value_grid": list(grid.shape),
        "threads": threads,
        "sampling": sampling,
        "dtype": dtype,
        "iterations": result.iterations,
        "loop_seconds": result.wall_time,
        "total_seconds": total,
        "cpu_seconds": cpu,
        "load_average_1min_start": load_start,
        "load_average_1min": os.getloadavg()[0],
        "accepted": int(result.accepted.sum()),
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "result_digest": digest[:16],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--values-root", type=Path, default=Path("outputs/grid"))
    parser.add_argument("--problems", nargs="+", default=list(PAPER))
    parser.add_argument("--threads", nargs="+", type=int, default=[1, 2])
    parser.add_argument("--sampling", default="uniform")
    parser.add_argument("--dtypes", nargs="+", default=["float64"], help="float64 and/or float32")
    parser.add_argument("--out", type=Path, default=Path("bench_results/ras.json"))
    parser.add_argument("--single", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.single:
        print(json.dumps(run_one(args.problems[0], args.values_root, args.threads[0], args.sampling, args.dtypes[0])))
        return
    rows = []
    runs = [(n, t, d) for n in args.problems for d in args.dtypes for t in args.threads]
    for name, threads, dtype in runs:
        cmd = [
            sys.executable, __file__, "--single", "--problems", name, "--threads", str(threads),
            "--values-root", str(args.values_root), "--sampling", args.sampling, "--dtypes", dtype,
        ]  # fmt: skip
        out = subprocess.run(cmd, capture_output=True, text=True, check=False)
        if out.returncode != 0:
            print(out.stderr.strip().splitlines()[-1] if out.stderr.strip() else f"{name} failed", file=sys.stderr)
            continue
        row = json.loads(out.stdout.strip().splitlines()[-1])
        paper = PAPER.get(name, {})
        row["paper_seconds"] = paper.get("seconds")
        row["paper_iterations"] = paper.get("iterations")
        row["speedup_vs_paper"] = paper["seconds"] / row["total_seconds"] if paper else None
        row["cpu_speedup_vs_paper"] = paper["seconds"] / row["cpu_seconds"] if paper else None
        rows.append(row)
    header = (
        f"{'problem':<13} {'candidates':>10} {'dtype':>7} {'thr':>3} {'iter':>5} {'paper it':>8} {'wall s':>7} "
        f"{'cpu s':>6} {'paper s':>7} {'wall x':>7} {'cpu x':>6} {'accepted':>8} {'peak MB':>7} {'load':>9} "
        f"{'digest':>16}"
    )
    print(header)
    for r in rows:
        print(
            f"{r['problem']:<13} {r['candidates']:>10} {r['dtype']:>7} {r['threads']:>3} {r['iterations']:>5} "
            f"{r['paper_iterations'] or '':>8} {r['total_seconds']:>7.2f} {r['cpu_seconds']:>6.2f} "
            f"{r['paper_seconds'] or '':>7} {r['speedup_vs_paper'] or 0:>6.1f}x "
            f"{r['cpu_speedup_vs_paper'] or 0:>5.1f}x "
            f"{r['accepted']:>8} {r['peak_rss_mb']:>7.0f} "
            f"{r['load_average_1min_start']:>4.1f}-{r['load_average_1min']:<4.1f} {r['result_digest']:>16}"
        )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    machine = {"platform": platform.platform(), "processor": platform.processor(), "python": platform.python_version()}
    try:
        import torch

        machine["torch"] = torch.__version__
    except ImportError:
        pass
    payload = {"date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "machine": machine, "rows": rows}
    write_json_atomic(args.out, payload)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
