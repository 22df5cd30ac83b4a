"""Neural RAS sets against grid-only ones: IoU, grid-check removals, robustness, propagation time.

    python scripts/bench_neural_ras.py --runs outputs/bench_runs --problems paper_di1
    python scripts/bench_neural_ras.py --runs outputs/bench_runs --train          # train what is missing
    python scripts/bench_neural_ras.py --problems paper_di1 --diagnose bench_results/neural_ras_diagnosis.json

For each problem: grid values (solved on ``--grid-shape`` or loaded from ``--grid-dir/<problem>``),
trained networks from ``<runs>/<problem>/<value>/`` (``--train`` trains the missing ones with the
shipped experiment configs where there are some), then on the candidate grid (401 x 401 for the
double integrators, 71 x 71 x 51 for Dubins, or ``--candidates``). The default Dubins problem is
``paper_dubins_pi`` (``|u| <= pi``): with the paper's ``|u| <= 1`` the grid R-CLVF has no ``I_M``,
so nothing is certifiable (``conf/problem/paper_dubins.yaml``). On each:

* Algorithm 1 with the grid ACSs (the grid-only RAS set) and with the neural ACSs alone, timed (when
  the neural R-CLVF has no ``I_M`` of its own the networks alone accept nothing, and the certified
  run, which needs none, is the timed neural propagation, by its loop time as the grid run's;
  ``neural_alone_run`` says why);
* the certified run (neural ACSs + grid cross-check, :func:`neural_ras.certification.certify`,
  finish rule ``--finish``), timed: its IoU with the grid-only set, the states the neural ACSs
  accept that the grid check removes;
* the grid-only run with the neural runs' settings (buffer, stabilize rate): the IoU of the
  certified set with it (``iou_same_settings``) separates the networks' error from the sampling
  choice, which moves the grid-only set too;
* the grid-only run with the next control seed (``grid_other_seed_iou``): Algorithm 1 accepts a state
  when its one sampled control signal succeeds, so two seeds' sets differ, and their IoU is the
  floor below which an IoU with the grid-only set says nothing about the networks;
* the robustness re-runs of the certified procedure (:func:`neural_ras.certification.certified_robustness_reruns`:
  neural ACSs with the grid checks) on the certified states, and of the grid-only run on its states
  (:func:`neural_ras.robustness.robustness_reruns`): on a disturbed problem (DI 3, Dubins) Algorithm 1
  itself accepts states that another disturbance sequence makes fail (BENCHMARKS.md, Algorithm 1).

The neural runs sample with the buffer of :class:`neural_ras.neural_ras_run.NeuralMargin`
(``--margin-factor``, 0 = the grid run's settings) and demand the stabilize rate
``--stabilize-rate * hat_gamma`` (:func:`neural_ras.neural_ras_run.neural_problem`); the grid-only
run keeps the default settings and the problem's ``hat_gamma``. ``--finish neural --stabilize-rate 1``
gives the earlier certification (neural ``I_M`` test, grid check at acceptance).
``--diagnose PATH`` explains every state the grid-only run accepts and the certified run rejects
(:func:`neural_ras.certification.explain_rejections`: reason, removal time, the half-space that
emptied, neural against grid value, slack and gradient there), prints the grouped table and writes
the per-state rows to PATH; every k-th of them when there are more than ``--diagnose-limit`` (the
recorded trajectories cost memory: 23000 DI2 states over up to 3000 steps were killed for memory at 22 GB).

Goals: no certified state fails the robustness re-runs (on a disturbed problem the grid-only set
fails them too, so ``certified_fail_share_at_most_grid_only`` compares the two shares); IoU >= 0.95
on DI problem 1; neural
propagation within 10x the grid ACS time (wall and CPU seconds; the certified run's CPU seconds,
grid checks included, are reported next to them). Problems without trained runs are reported as not
measured. Prints a table and writes ``--out`` (JSON).
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import os
import platform
import time
from pathlib import Path
from typing import Any

import torch

from neural_ras.certification import (
    FINISH_RULES,
    CertificationSettings,
    certified_robustness_reruns,
    certify,
    explain_rejections,
    grid_checks,
    neural_margin,
    neural_problem,
    robustness_reruns,
    set_overlap,
)
from neural_ras.domain import Grid
from neural_ras.grid.settings import SolverSettings
from neural_ras.grid.value_function import GridValueFunction
from neural_ras.ground_truth import compute_problem_values
from neural_ras.io import write_json_atomic
from neural_ras.neural.runs import RunInputError, load_neural_values
from neural_ras.problem import Problem, load_problem
from neural_ras.propagation import EmptyIMError, PropagationSettings, propagate
from neural_ras.propagation.modes import PaperMode
from neural_ras.workflows.train import experiment_name, train_runs

# Candidate grids by state dimension: the 401 x 401 (double integrators) and 71 x 71 x 51 (Dubins).
CANDIDATES = {2: (401, 401), 3: (71, 71, 51)}
# Values without a shipped experiment config: converged kinds need a training horizon (and a cap).
PER_VALUE = {
    "avoid_forever": ["value_settings.horizon=5.0"],
    "rclvf": ["value_settings.horizon=20.0", "value_settings.divergence_cap=30.0", "model.output_scale=5.0"],
}


def grid_values_for(problem: Problem, grid_dir: Path | None, accuracy: str) -> dict[str, GridValueFunction]:
    """Load ``<grid_dir>/<name>.npz`` when all exist, else solve on the problem grid."""
    names = PaperMode(problem).value_names()
    if grid_dir is not None and all((grid_dir / f"{n}.npz").is_file() for n in names):
        return {n: GridValueFunction.load(grid_dir / f"{n}.npz") for n in names}
    return compute_problem_values(problem, SolverSettings(accuracy=accuracy))


def neural_values_for(problem: Problem, runs: Path, train: bool, train_overrides: list[str]):
    """The trained networks, training the missing values first when ``train``; None when absent."""
    folder = runs / problem.name
    names = PaperMode(problem).value_names()
    missing = [n for n in names if not (folder / n / "checkpoints").is_dir()]
    if missing and not train:
        return None, f"no trained runs for {missing} in {folder} (pass --train)"
    if missing:
        start = time.perf_counter()
        coarse = f"validation.grid_shape=[{','.join(str(max(21, s // 4)) for s in problem.grid.shape)}]"
        per_value = {
            n: [] if experiment_name(problem.name, n) else [*PER_VALUE.get(n, []), coarse] for n in missing
        }
        train_runs(problem.name, folder, missing, ["trainer.enable_progress_bar=false", *train_overrides], per_value)
        print(f"{problem.name}: trained {missing} in {time.perf_counter() - start:.0f} s")
    try:
        return load_neural_values(problem, folder, names=names), None
    except RunInputError as err:
        return None, str(err)


def bench_problem(args: argparse.Namespace, name: str) -> dict[str, Any]:
    problem = load_problem(name)
    if args.grid_shape and len(args.grid_shape) == problem.dynamics.state_dim:
        problem = load_problem(name, {"shape": args.grid_shape})
    neural, why = neural_values_for(problem, Path(args.runs), args.train, args.train_override)
    if neural is None:
        return {"problem": name, "measured": False, "reason": why}
    grid_dir = Path(args.grid_dir) / name if args.grid_dir else None
    start = time.perf_counter()
    grid_values = grid_values_for(problem, grid_dir, args.accuracy)
    grid_seconds = time.perf_counter() - start
    base = problem.candidate_grid()
    shape = tuple(args.candidates) if args.candidates else CANDIDATES[problem.dynamics.state_dim]
    candidates = Grid(base.lo, base.hi, shape, base.periodic_dims)
    states = candidates.states().reshape(-1, problem.dynamics.state_dim)
    settings = PropagationSettings(mode="paper")
    margin = neural_margin(problem, neural, grid_values, settings, factor=args.margin_factor)
    neural_settings = margin.apply(settings)
    net_problem = neural_problem(problem, args.stabilize_rate)
    certification = CertificationSettings(finish=args.finish)
    load_start = os.getloadavg()[0]
    cpu = time.process_time()
    grid_run = propagate(problem, grid_values, states, settings=settings)
    grid_cpu = time.process_time() - cpu
    cpu = time.process_time()
    try:
        neural_run = propagate(net_problem, neural, states, settings=neural_settings)
        no_neural_im = None
    except EmptyIMError as err:  # the certified run (grid finish) needs no neural I_M; the alone run does
        neural_run, no_neural_im = None, str(err)
    neural_cpu = time.process_time() - cpu
    start, cpu = time.perf_counter(), time.process_time()
    out = certify(net_problem, neural, grid_values, states, settings=neural_settings,
        certification=certification, grid_result=grid_run, neural_result=neural_run)
    certify_seconds, certify_cpu = time.perf_counter() - start, time.process_time() - cpu
    # without a neural-alone run the propagation with neural ACSs to time is the certified run (grid checks
    # included), by its loop time as the grid run's; its CPU seconds also hold certify's setup
    timed = neural_run if neural_run is not None else out.result
    neural_seconds, neural_iterations = timed.wall_time, timed.iterations
    if neural_run is None:
        neural_cpu = certify_cpu
    grid_same = propagate(net_problem, grid_values, states, settings=neural_settings)
    # Algorithm 1 accepts a state when its one sampled control signal succeeds: two grid-only runs that differ
    # only in the control seed bound how close any other run's set can come (the IoU's sampling floor)
    grid_reseeded = propagate(problem, grid_values, states, settings=dataclasses.replace(settings,
        seed=settings.seed + 1))
    same = set_overlap(out.result.accepted, grid_same.accepted)
    robust = certified_robustness_reruns(
        net_problem, neural, grid_values, states[out.result.accepted], settings=neural_settings,
        certification=certification, seeds=range(args.seeds)
    )
    # the grid-only set under the same re-runs: on a disturbed problem Algorithm 1 certifies one closed-loop run
    # under one disturbance sequence, so some accepted states fail under others whatever the values
    grid_robust = robustness_reruns(problem, grid_values, states[grid_run.accepted], settings=settings,
        seeds=range(args.seeds),
                                   im_level=grid_run.im_level)
    report = out.report
    diagnosis = None
    if args.diagnose:
        lost = grid_run.accepted & ~out.result.accepted
        if bool(lost.any()):
            rows = lost.nonzero().flatten()
            rows = rows[:: max(1, -(-rows.numel() // args.diagnose_limit))]
            print(f"{name}: explaining {rows.numel()} of {int(lost.sum())} states only the grid-only run accepts")
            checks = grid_checks(net_problem, grid_values, certification)
            table = explain_rejections(net_problem, neural, grid_values, states[rows], settings=neural_settings,
                checks=checks,
                                       im_level=certification.run_im_level)
            diagnosis = table.summary()
            print_diagnosis(name, diagnosis)
            path = Path(args.diagnose)
            write_json_atomic(path.with_name(f"{path.stem}_{name}{path.suffix}"),
                              {"problem": name, "summary": diagnosis, "rows": table.rows()})
    return {
        "problem": name,
        "measured": True,
        "grid_shape": list(problem.grid.shape),
        "candidate_shape": list(shape),
        "candidates": report.candidates,
        "grid_accepted": report.grid_only_accepted,
        "neural_accepted": report.neural_accepted,
        "certified": report.certified,
        "grid_removed": report.grid_removed,
        "grid_removed_reasons": report.grid_removed_reasons,
        "removed_otherwise": report.removed_otherwise,
        "gained": report.gained,
        "iou": report.iou,
        "only_certified": report.only_certified,
        "only_grid": report.only_grid,
        "grid_same_settings_accepted": int(grid_same.accepted.sum()),
        "iou_same_settings": same["iou"],
        "grid_same_settings_iou_with_grid": set_overlap(grid_same.accepted, grid_run.accepted)["iou"],
        "grid_other_seed_iou": set_overlap(grid_reseeded.accepted, grid_run.accepted)["iou"],
        "robustness_failed": robust.to_json()["failed_in_any_run"],
        "robustness_runs": len(robust.runs),
        "grid_robustness_failed": grid_robust.to_json()["failed_in_any_run"],
        "grid_values_seconds": grid_seconds,
        "grid_acs_seconds": grid_run.wall_time,
        "neural_acs_seconds": neural_seconds,
        "time_ratio": neural_seconds / grid_run.wall_time if grid_run.wall_time > 0 else None,
        "neural_alone_run": no_neural_im or "made",
        "grid_acs_cpu_seconds": grid_cpu,
        "neural_acs_cpu_seconds": neural_cpu,
        "cpu_ratio": neural_cpu / grid_cpu if grid_cpu > 0 else None,
        "load_average": [load_start, os.getloadavg()[0]],
        "certified_run_seconds": certify_seconds,
        "certified_run_cpu_seconds": certify_cpu,
        "certified_cpu_ratio": certify_cpu / grid_cpu if grid_cpu > 0 else None,
        "stabilize_rate": args.stabilize_rate,
        "neural_hat_gamma": net_problem.hat_gamma,
        "iterations": {"grid": grid_run.iterations, "neural": neural_iterations},
        "certification": report.to_json(),
        "neural_margin": margin.to_json(),
        "neural_settings": neural_settings.to_json(),
        "diagnosis": diagnosis,
    }


def print_diagnosis(name: str, summary: list[dict[str, Any]]) -> None:
    """The grouped rejection table of :meth:`RejectionTable.summary`."""
    print(f"{name}: states the grid-only run accepts and the certified run rejects")
    head = (f"{'reason':<16}{'culprit':<15}{'mode':<14}{'count':>6}{'t_rm':>6}{'V_net':>9}{'V_grid':>9}"
            f"{'0.1w':>8}{'slack':>8}{'slack_g':>8}{'|dV err|':>9}")
    print(head)
    for g in summary:
        print(f"{g['reason']:<16}{g['culprit'] or '-':<15}{g['mode'] or '-':<14}{g['count']:>6}"
              f"{g['median_removal_times']:>6.2f}{g['median_value']:>9.4f}{g['median_reference_value']:>9.4f}"
              f"{g['median_band_upper']:>8.4f}{g['median_slack']:>8.3f}{g['median_reference_slack']:>8.3f}"
              f"{g['median_grad_error']:>9.3f}")


def goals(rows: list[dict[str, Any]]) -> dict[str, Any]:
    measured = [r for r in rows if r["measured"]]
    di1 = next((r for r in measured if r["problem"] == "paper_di1"), None)
    return {
        "no_certified_state_fails_robustness": all(r["robustness_failed"] == 0 for r in measured) if measured else None,
        # the share of certified states failing a re-run against the grid-only set's share under the same re-runs
        "certified_fail_share_at_most_grid_only": all(
            r["robustness_failed"] * max(r["grid_accepted"], 1) <= r["grid_robustness_failed"] * max(r["certified"], 1)
            for r in measured
        ) if measured else None,
        "di1_iou_at_least_0.95": None if di1 is None else bool(di1["grid_accepted"] and di1["iou"] >= 0.95),
        "neural_within_10x_grid_time": all(r["time_ratio"] is not None and r["time_ratio"] <= 10 for r in measured)
        if measured else None,
        "neural_within_10x_grid_cpu": all(r["cpu_ratio"] is not None and r["cpu_ratio"] <= 10 for r in measured)
        if measured else None,
    }


def print_table(rows: list[dict[str, Any]]) -> None:
    head = (f"{'problem':<14}{'cand.':>8}{'grid':>8}{'neural':>8}{'cert.':>8}{'removed':>9}{'IoU':>7}{'IoU_seed':>9}"
            f"{'rob.fail':>9}{'grid.rob':>9}{'t_grid':>9}{'t_neural':>10}{'ratio':>7}{'cpu_grid':>10}{'cpu_neural':>11}"
            f"{'cpu_cert':>10}")
    print(head)
    print("-" * len(head))
    for r in rows:
        if not r["measured"]:
            print(f"{r['problem']:<14}not measured: {r['reason']}")
            continue
        print(f"{r['problem']:<14}{r['candidates']:>8}{r['grid_accepted']:>8}{r['neural_accepted']:>8}"
              f"{r['certified']:>8}{r['grid_removed']:>9}{r['iou']:>7.3f}{r['grid_other_seed_iou']:>9.3f}"
              f"{r['robustness_failed']:>9}"
              f"{r['grid_robustness_failed']:>9}"
              f"{r['grid_acs_seconds']:>8.1f}s{r['neural_acs_seconds']:>9.1f}s{r['time_ratio']:>7.2f}"
              f"{r['grid_acs_cpu_seconds']:>9.1f}s{r['neural_acs_cpu_seconds']:>10.1f}s"
              f"{r['certified_run_cpu_seconds']:>9.1f}s")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--problems", nargs="+", default=["paper_di1", "paper_di2", "paper_di3", "paper_dubins_pi"])
    parser.add_argument("--runs", default="outputs/bench_runs", help="<runs>/<problem>/<value>/ training runs")
    parser.add_argument("--train", action="store_true", help="train the missing values first")
    parser.add_argument("--train-override", nargs="*", default=[], help="Hydra overrides for the training")
    parser.add_argument("--grid-dir", default=None, help="<grid-dir>/<problem>/<value>.npz from neural-ras-grid")
    parser.add_argument("--grid-shape", nargs="+", type=int, default=None,
                        help="solver grid (of the problems with as many dims)")
    parser.add_argument("--accuracy", default="high", help="solver preset when solving")
    parser.add_argument("--candidates", nargs="+", type=int, default=None, help="candidate grid shape")
    parser.add_argument("--seeds", type=int, default=2, help="robustness re-runs per disturbance policy")
    parser.add_argument("--threads", type=int, default=None, help="torch threads for the propagation")
    parser.add_argument("--margin-factor", type=float, default=1.0,
                        help="neural sampling buffer K = factor * the networks' error in units of w (0: none)")
    parser.add_argument("--stabilize-rate", type=float, default=0.5,
                        help="the neural stabilize ACS demands rate stabilize_rate * hat_gamma (1: the problem's)")
    parser.add_argument("--finish", choices=FINISH_RULES, default="grid",
                        help="grid: the grid's I_M test finishes a state; neural: the network's, then the grid check")
    parser.add_argument("--diagnose", default=None,
                        help="explain the states only the grid-only run accepts; rows to PATH_<problem>.json")
    parser.add_argument("--diagnose-limit", type=int, default=2000,
                        help="explain at most this many states (every k-th; trajectories are kept in memory)")
    parser.add_argument("--out", default="bench_results/neural_ras.json")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)  # this process's threads, as a tool's
    rows = []
    for name in args.problems:
        rows.append(bench_problem(args, name))
        print_table(rows[-1:])
    print()
    print_table(rows)
    result = {
        "benchmark": "neural_ras",
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "machine": {"platform": platform.platform(), "cpu_threads": torch.get_num_threads(),
                    "cuda": torch.cuda.is_available()},
        "args": vars(args),
        "rows": rows,
        "goals": goals(rows),
    }
    print(json.dumps(result["goals"]))
    write_json_atomic(args.out, result)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
