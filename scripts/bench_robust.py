"""Robust mode against paper mode: what each mechanism buys, measured on one problem's grid values.

    python scripts/bench_robust.py --problem cart1d_disturbed --values /tmp/grid/cart1d_disturbed
    python scripts/bench_robust.py --problem paper_di3 --values /tmp/grid/paper_di3 --candidates 51 51

The values are ``<values>/<name>.npz`` as ``neural-ras-grid problem=<p> mode=both`` writes them (the
problem's grid is taken from the files; missing ones are an error, not solved here). For each case:

* ``paper``: Algorithm 1 as written (reach values, worst-case disturbance of the active value);
* ``robust, no held-step``: the chained and finish values, held-step margins off;
* ``robust``: the defaults of ``neural-ras-ras`` (held-step margins on, value-optimal sampling);
* ``robust, uniform``: the paper's random control instead (and ``seed 1``, ``K draws``: ``--draws``
  control signals per candidate);

it reports the accepted count, the run's seconds, the falsification gate's removals per adversary,
the scenario bound (``--scenario-runs`` random (state, signal) pairs, failure probability <= epsilon at
confidence 1 - 1e-6), and for the seed study the IoU of the accepted sets of seeds 0 and 1. Prints a
table and writes ``bench_results/robust_<problem>.json`` (``--out``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import sys
import time
from pathlib import Path

import torch

from neural_ras.acs import ACSSettings, HeldStepCache
from neural_ras.certification import GateSettings, falsification_gate
from neural_ras.domain import Grid
from neural_ras.grid.value_function import GridValueFunction
from neural_ras.io import write_json_atomic
from neural_ras.problem import load_problem
from neural_ras.propagation import PropagationSettings, propagate
from neural_ras.propagation.modes import MODES, value_names_of


def load_values(problem_name: str, folder: Path):
    """The problem on the files' grid and every value of both modes from ``folder``."""
    probe = load_problem(problem_name)
    names = value_names_of(probe, list(MODES))
    missing = [n for n in names if not (folder / f"{n}.npz").is_file()]
    if missing:
        raise SystemExit(f"{folder} lacks {missing}; run: neural-ras-grid problem={problem_name} value_set=both "
                         f"output_dir={folder}")
    values = {n: GridValueFunction.load(folder / f"{n}.npz") for n in names}
    grid = values[names[0]].grid
    problem = load_problem(problem_name, {"lo": list(grid.lo), "hi": list(grid.hi), "shape": list(grid.shape)})
    return problem, values


def iou(a: torch.Tensor, b: torch.Tensor) -> float:
    union = int((a | b).sum())
    return int((a & b).sum()) / union if union else 1.0


def run_case(problem, values, states, settings: PropagationSettings, gate: GateSettings) -> dict:
    cache = HeldStepCache()  # the run's held-step frames reused by the gate, as neural-ras-ras does
    start = time.perf_counter()
    result = propagate(problem, values, states, settings=settings, held_step_cache=cache)
    run_seconds = time.perf_counter() - start
    gated, report = falsification_gate(problem, values, result, gate=gate, held_step_cache=cache)
    scenario = report.scenario
    return {
        "accepted": int(result.accepted.sum()),
        "accepted_after_gate": int(gated.accepted.sum()),
        "falsified_states": report.falsified_states,
        "falsified_pairs": {k: v for k, v in report.falsified_pairs.items() if v},
        "scenario_runs": scenario.runs if scenario else 0,
        "scenario_failures": scenario.failures if scenario else 0,
        "scenario_epsilon": scenario.epsilon if scenario else None,
        "run_seconds": run_seconds,
        "gate_seconds": report.seconds,
        "reasons": {k: v for k, v in result.reason_counts().items() if v},
        "_accepted": gated.accepted,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--problem", default="cart1d_disturbed")
    parser.add_argument("--values", type=Path, required=True)
    parser.add_argument("--candidates", type=int, nargs="+", default=None,
                        help="candidate grid shape (default: the problem's candidate grid)")
    parser.add_argument("--draws", type=int, default=4)
    parser.add_argument("--cases", nargs="+", default=None,
                        help="run only these cases (default: all), e.g. paper robust")
    parser.add_argument("--scenario-runs", type=int, default=2000)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    problem, values = load_values(args.problem, args.values)
    cand = problem.candidate_grid()
    if args.candidates is not None:
        cand = Grid(cand.lo, cand.hi, tuple(args.candidates), cand.periodic_dims)
    states = cand.states(torch.float64).reshape(-1, problem.dynamics.state_dim)
    gate = GateSettings(scenario_runs=args.scenario_runs)
    robust = PropagationSettings(mode="robust")
    uniform = dataclasses.replace(robust, sampling="uniform")
    cases = {
        "paper": PropagationSettings(mode="paper"),
        "robust, no held-step": dataclasses.replace(robust, acs=ACSSettings(held_step_margins=False)),
        "robust": robust,
        "robust, uniform": uniform,
        "robust, uniform, seed 1": dataclasses.replace(uniform, seed=1),
        f"robust, uniform, {args.draws} draws": dataclasses.replace(uniform, draws=args.draws),
        "paper, seed 1": PropagationSettings(mode="paper", seed=1),
    }
    if args.cases is not None:
        unknown = sorted(set(args.cases) - set(cases))
        if unknown:
            raise SystemExit(f"unknown cases {unknown}; expected some of {list(cases)}")
        cases = {label: cases[label] for label in args.cases}
    load_start = os.getloadavg()[0]
    rows = {}
    for label, settings in cases.items():
        rows[label] = run_case(problem, values, states, settings, gate)
        print(f"{label}: {json.dumps({k: v for k, v in rows[label].items() if not k.startswith('_')})}",
              file=sys.stderr, flush=True)
    seeds = {case: iou(rows[case]["_accepted"], rows[f"{case}, seed 1"]["_accepted"])
             for case in ("paper", "robust, uniform") if case in rows and f"{case}, seed 1" in rows}
    print(f"{args.problem}: {states.shape[0]} candidates on values {list(problem.grid.shape)}")
    print(f"{'case':<26} {'accepted':>8} {'gated':>6} {'falsified':>9} {'scenario':>10} {'epsilon':>8} "
          f"{'run s':>7} {'gate s':>7}")
    for label, r in rows.items():
        print(f"{label:<26} {r['accepted']:>8} {r['accepted_after_gate']:>6} {r['falsified_states']:>9} "
              f"{r['scenario_failures']:>4}/{r['scenario_runs']:<5} {r['scenario_epsilon'] or 0:>8.2g} "
              f"{r['run_seconds']:>7.1f} {r['gate_seconds']:>7.1f}")
    for case, value in seeds.items():
        print(f"IoU of the gated sets of seeds 0 and 1, {case}: {value:.3f}")
    out = args.out or Path(f"bench_results/robust_{args.problem}.json")
    out.parent.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out, {
        "problem": args.problem,
        "candidates": int(states.shape[0]),
        "candidate_shape": list(cand.shape),
        "value_grid": list(problem.grid.shape),
        "threads": args.threads,
        "load_average_1min_start": load_start,
        "load_average_1min_end": os.getloadavg()[0],
        "machine": {"platform": platform.platform(), "python": platform.python_version(),
                    "torch": torch.__version__, "cpus": os.cpu_count()},
        "cases": {label: {k: v for k, v in r.items() if not k.startswith("_")} for label, r in rows.items()},
        "seed_iou": seeds,
    })


if __name__ == "__main__":
    main()
