"""The certified pipeline at scale, as a user meets it: each command in a fresh process, an empty compile cache
(a private folder under ``--work``), the tools' defaults; wall time per phase and each process's peak RSS.

    python scripts/bench_scale.py                                  # every case (about an hour on 2 cores)
    python scripts/bench_scale.py --cases di3 di_reach hj_di_reach # some of them
    python scripts/bench_scale.py --small                          # small grids: a check of the script

Cases:

* ``dubins``: ``neural-ras-grid problem=paper_dubins_pi value_set=robust``, then ``neural-ras-ras
  problem=paper_dubins_pi`` (robust, the gate); phases: the grid values (the grid process), Algorithm 1
  (``propagation_seconds``) and the gate (``gate.seconds``) of the ras process.
* ``di3``: ``neural-ras-grid problem=paper_di3 value_set=both grid.shape=[201,201]``, then ``neural-ras-ras``
  on 401 x 401 candidates in robust mode (run and gate) and in paper mode (the run alone): their ratio.
* ``di_reach``: ``solve_value(paper_di1, "reach_1")`` (401^2, 1 s) in a fresh process with an empty cache;
  ``hj_di_reach``: hj_reachability's compile + run of the same solve (``pip install -e .[bench]``).
* ``dubins4d``: ``neural-ras-grid problem=dubins4d``, then ``neural-ras-ras problem=dubins4d`` (robust, the gate).

Peak RSS is the process's own (``resource.getrusage(RUSAGE_CHILDREN)`` after it, the largest resident set of
the processes waited for so far, so each case's processes run in a fresh child of their own). Writes
``bench_results/scale.json`` (``--out``) and prints a table; the load average before each case is kept.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import shutil
import subprocess
import sys
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
CASES = ("dubins", "di3", "di_reach", "hj_di_reach", "dubins4d")
# Small sizes (``--small``): the grid tool's, then the ras tool's (which also takes the grid's, to read the values).
SMALL = {"paper_dubins_pi": (["grid.shape=[57,57,25]"], ["candidates.shape=[31,31,21]"]),
         "paper_di3": (["grid.shape=[81,81]"], ["candidates.shape=[81,81]"]),
         "dubins4d": (["grid.shape=[21,21,9,16]"], ["candidates.shape=[7,7,4,3]"])}


def _commit() -> str:
    done = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True)
    return done.stdout.strip() or "unknown"


def _measured(cmd: list[str], work: Path, codes: tuple[int, ...] = (0,)) -> dict[str, Any]:
    """Run ``cmd`` in a child that reports its own child's wall seconds and peak RSS (MiB); an exit code outside
    ``codes`` stops the benchmark."""
    probe = ("import json, resource, subprocess, sys, time; t = time.perf_counter(); "
             "done = subprocess.run(sys.argv[1:], capture_output=True, text=True); "
             "print(json.dumps({'rc': done.returncode, 'wall_s': time.perf_counter() - t, "
             "'peak_rss_mib': resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024, "
             "'stderr': done.stderr[-3000:], 'last_line': (done.stdout.strip().splitlines() or [''])[-1]}))")
    env = {**os.environ, "TORCHINDUCTOR_CACHE_DIR": str(work / "inductor"), "MPLBACKEND": "Agg"}
    done = subprocess.run([sys.executable, "-c", probe, *cmd], cwd=work, env=env, capture_output=True, text=True)
    row = json.loads(done.stdout.strip().splitlines()[-1])
    if row["rc"] not in codes:
        raise SystemExit(f"{' '.join(cmd)} failed ({row['rc']}):\n{row['stderr']}")
    row.pop("stderr")
    return row


def _tool(tool: str, args: list[str], work: Path) -> dict[str, Any]:
    return _measured([sys.executable, "-m", f"neural_ras.cli.{tool}", "plot=false", *args], work)


def _pipeline(problem: str, grid_args: list[str], ras_args: list[str], work: Path, small: bool) -> dict[str, Any]:
    """``neural-ras-grid`` then ``neural-ras-ras`` on ``problem`` with an empty cache: the phases and peaks."""
    shutil.rmtree(work / "inductor", ignore_errors=True)
    grid_sizes, ras_sizes = SMALL[problem] if small else ([], [])
    grid_dir, ras_dir = work / "grid" / problem, work / "ras" / problem
    grid = _tool("grid", [f"problem={problem}", f"output_dir={grid_dir}", "progress=false", *grid_args, *grid_sizes],
                 work)
    ras = _tool("ras", [f"problem={problem}", f"grid_dir={grid_dir}", f"output_dir={ras_dir}", *ras_args,
                        *grid_sizes, *ras_sizes], work)
    report = json.loads((ras_dir / "report.json").read_text())
    gate = report.get("gate") or {}
    scenario = gate.get("scenario") or {}
    return {"grid_s": grid["wall_s"], "grid_peak_rss_mib": grid["peak_rss_mib"], "ras_s": ras["wall_s"],
            "ras_peak_rss_mib": ras["peak_rss_mib"], "run_s": report["propagation_seconds"],
            "gate_s": gate.get("seconds"), "accepted": report["accepted"], "candidates": report["candidates"],
            "falsified": gate.get("falsified_states"), "scenario_failures": scenario.get("failures"),
            "scenario_runs": scenario.get("runs"), "epsilon": scenario.get("epsilon"), "mode": report["mode"],
            "total_s": grid["wall_s"] + ras["wall_s"]}


def _di3(work: Path, small: bool) -> dict[str, Any]:
    """DI 3: robust mode's run and gate against paper mode's run on the same candidates and values."""
    grid_sizes, ras_sizes = SMALL["paper_di3"] if small else (["grid.shape=[201,201]"], ["candidates.shape=[401,401]"])
    shutil.rmtree(work / "inductor", ignore_errors=True)
    grid_dir = work / "grid" / "paper_di3"
    grid = _tool("grid", ["problem=paper_di3", f"output_dir={grid_dir}", "progress=false", "value_set=both",
                          *grid_sizes], work)
    out: dict[str, Any] = {"grid_s": grid["wall_s"], "grid_peak_rss_mib": grid["peak_rss_mib"]}
    for mode in ("robust", "paper"):
        folder = work / "ras" / f"paper_di3_{mode}"
        row = _tool("ras", ["problem=paper_di3", f"grid_dir={grid_dir}", f"output_dir={folder}", f"ras.mode={mode}",
                            *grid_sizes, *ras_sizes], work)
        report = json.loads((folder / "report.json").read_text())
        gate = report.get("gate") or {}
        out.update({f"{mode}_wall_s": row["wall_s"], f"{mode}_peak_rss_mib": row["peak_rss_mib"],
                    f"{mode}_run_s": report["propagation_seconds"], f"{mode}_gate_s": gate.get("seconds"),
                    f"{mode}_accepted": report["accepted"]})
    out["robust_over_paper"] = (out["robust_run_s"] + out["robust_gate_s"]) / out["paper_run_s"]
    return out


def _single(case: str, work: Path, small: bool) -> dict[str, Any]:
    """``di_reach`` or ``hj_di_reach`` in a fresh process (bench_cold.py's single-case runners)."""
    shutil.rmtree(work / "inductor", ignore_errors=True)
    kind, which = ("ours", "reach_1") if case == "di_reach" else ("hj", "1")
    row = _measured([sys.executable, str(ROOT / "scripts" / "bench_cold.py"), "--single", kind, "paper_di1", which,
                     *(["--small"] if small else [])], work)
    return {"process_s": row["wall_s"], "peak_rss_mib": row["peak_rss_mib"], **json.loads(row["last_line"])}


def run_case(case: str, work: Path, small: bool) -> dict[str, Any]:
    if case == "dubins":
        return _pipeline("paper_dubins_pi", ["value_set=robust"], [], work, small)
    if case == "di3":
        return _di3(work, small)
    if case == "dubins4d":
        return _pipeline("dubins4d", [], [], work, small)
    return _single(case, work, small)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--cases", nargs="+", default=list(CASES), choices=CASES)
    parser.add_argument("--small", action="store_true", help="small grids (a quick check of the script)")
    parser.add_argument("--work", type=Path, default=Path("bench_results/scale_work"))
    parser.add_argument("--out", type=Path, default=Path("bench_results/scale.json"))
    args = parser.parse_args(argv)
    work = args.work.resolve()
    work.mkdir(parents=True, exist_ok=True)
    rows = []
    for case in args.cases:
        load = os.getloadavg()[0]
        result = run_case(case, work, args.small)
        rows.append({"case": case, "load_average_1min": load, "result": result})
        print(f"{case:<12} load {load:5.2f}  {json.dumps(result)}", flush=True)
    record = {"date": datetime.now(timezone.utc).isoformat(timespec="minutes"), "commit": _commit(),
              "machine": {"platform": platform.platform(), "cpus": os.cpu_count(), "processor": platform.processor()},
              "small": args.small, "rusage_self_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
              "cases": rows}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(record, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
