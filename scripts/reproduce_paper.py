"""Reproduce the paper's five examples: the 1D cart ACS (Fig. 1), DI problems 1-3 (Figs. 2-4) and
the Dubins car (Fig. 5), with figures and a table against the paper.

    python scripts/reproduce_paper.py --quick                 # coarse grids (minutes)
    python scripts/reproduce_paper.py --values-root /tmp/grid # reuse neural-ras-grid outputs
    python scripts/reproduce_paper.py --out outputs/reproduce --seeds 5

For each RAS example: value functions are loaded from ``<values-root>/<problem>/<name>.npz`` when
present (and on the configured grid), else solved and saved under ``<out>/values/<problem>``;
Algorithm 1 runs on the candidates with the named states tracked; the table has iterations, time,
accepted states and area next to the paper's, the named-trajectory outcomes (the default seed, and
the success rate over ``--seeds`` control seeds plus the ``value_optimal`` outcome, since a
uniformly sampled CSSP run is random) and, for problem 1, the overlap with the classic reach-avoid
set. Writes ``<out>/table.md``, ``<out>/results.json`` and one PNG per example.

R-CLVF offsets ``a``: the cart uses ``a = 0`` (the paper's closed form), DI problems 1-3 the
solver's computed ``a`` (``min V_0`` plus the solver's two-cell ``offset_margin``; with ``a = 0``
the grid R-CLVF diverges everywhere; problem 3 gets about 0.27 on 201^2), and the Dubins car the
paper's ``a = 0.8``. With the paper's ``|u| <= 1`` no disc of radius below 1 around the POI is
robustly invariant (at a point of largest distance ``rho`` from the POI a path has curvature
``>= 1/rho``), so ``a = 0.8`` has an empty SRCIS and the grid R-CLVF rightly diverges; the solver's
gamma = 0 pass does not converge for the Dubins car (the scheme's dissipation acts like noise on
its neutrally stable orbits) and every ``a`` that keeps an SRCIS on a CPU grid (``a >= ~2``) makes
the SRCIS meet the obstacle box, so that example reports "no I_M". ``paper_dubins_pi`` (the authors'
code's ``|u| <= pi``, ``a = 1.2``) runs the 3-D pipeline end to end.

``--quick`` grids: DI problem 3 stays at 201^2 because on 101^2 the R-CLVF's valley near the
obstacle side of the SRCIS is too coarse for ``hat_gamma = 0.1`` and every stabilize ACS empties.
Problems with a disturbance also get a robustness re-run of their accepted states
(``--robustness-seeds`` uniform and bang-bang disturbance sequences). Each example runs in every mode
of ``--modes`` (default ``paper robust``): the paper's Algorithm 1, and robust mode (the chained values,
held-step margins and the falsification gate, ``--scenario-runs`` random runs for its bound).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import torch

from neural_ras.acs import ACSSettings, intersect, stabilize_halfspace
from neural_ras.certification import GateSettings, falsification_gate, robustness_reruns
from neural_ras.grid.settings import SolverSettings
from neural_ras.grid.value_function import GridValueFunction
from neural_ras.ground_truth import selected_names, solve_value
from neural_ras.io import atomic_path, write_json_atomic
from neural_ras.plotting.figures import save_figure
from neural_ras.plotting.ras import ras_figure
from neural_ras.problem import Problem, load_problem
from neural_ras.propagation import EmptyIMError, PropagationSettings, Reason, compute_im_level, propagate
from neural_ras.propagation.modes import resolve_mode

PAPER = {
    "paper_di1": {"iterations": 144, "seconds": 39.13, "candidates": "401x401"},
    "paper_di2": {"iterations": 580, "seconds": 149.40, "candidates": "401x401"},
    "paper_di3": {"iterations": 235, "seconds": 153.34, "candidates": "401x401"},
    "paper_dubins": {"iterations": 132, "seconds": 189.78, "candidates": "71x71x51"},
    "paper_dubins_pi": {"iterations": 132, "seconds": 189.78, "candidates": "71x71x51"},
}
OFFSETS = {
    "cart1d": 0.0,
    "paper_di1": None,
    "paper_di2": None,
    "paper_di3": None,
    "paper_dubins": 0.8,
    "paper_dubins_pi": 1.2,
}
QUICK_GRIDS = {
    "paper_di1": {"shape": [101, 101]},
    "paper_di2": {"shape": [101, 101]},
    "paper_di3": {"shape": [201, 201]},
    "paper_dubins": {"shape": [57, 57, 31]},
    "paper_dubins_pi": {"shape": [57, 57, 31]},
}
QUICK_CANDIDATES = {"paper_dubins": (36, 36, 26), "paper_dubins_pi": (36, 36, 26)}


def cart_figure(out: Path, solver: SolverSettings) -> dict:
    """Fig. 1: the cart's stabilize ACS bounds for (gamma, hat_gamma) = (0.3, 0), (0.3, 0.3), (0.5, 0.3)."""
    base = load_problem("cart1d")
    cases = [(0.3, 0.0), (0.3, 0.3), (0.5, 0.3)]
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8), sharey=True)
    rows = []
    x = torch.linspace(-0.999, 0.999, 1001, dtype=torch.float64).unsqueeze(-1)
    for ax, (gamma, hat_gamma) in zip(axes, cases):
        problem = dataclasses.replace(base, gamma=gamma, hat_gamma=min(hat_gamma, 0.999 * gamma), rclvf_offset=0.0)
        rclvf = solve_value(problem, "rclvf", solver)
        hs = stabilize_halfspace("rclvf", problem.dynamics, rclvf, x, hat_gamma=hat_gamma, settings=ACSSettings())
        aset = intersect([hs], *problem.dynamics.box("control", x))
        lower = torch.where(aset.empty, torch.nan, aset.vertices[:, 0, 0]).numpy()
        upper = torch.where(aset.empty, torch.nan, aset.vertices[:, 1, 0]).numpy()
        z = x[:, 0].abs()
        bound = torch.where(z <= 1 / (1 + gamma), -(1 + hat_gamma) * z, -z - (hat_gamma / gamma) * (1 - z))
        exact_upper = torch.where(x[:, 0] > 0, bound.clamp(-1, 1), torch.ones_like(z)).numpy()
        exact_lower = torch.where(x[:, 0] < 0, (-bound).clamp(-1, 1), -torch.ones_like(z)).numpy()
        xs = x[:, 0].numpy()
        ax.plot(xs, upper, color="tab:blue", label="upper bound (grid R-CLVF)")
        ax.plot(xs, lower, color="tab:green", label="lower bound (grid R-CLVF)")
        ax.plot(xs, exact_upper, "k:", lw=1, label="closed form (docs/architecture.md)")
        ax.plot(xs, exact_lower, "k:", lw=1)
        ax.set_title(f"gamma = {gamma}, hat_gamma = {hat_gamma}")
        ax.set_xlabel("x")
        outer = (z > 1 / (1 + gamma)) & (z < 0.98)
        rows.append(
            {
                "gamma": gamma,
                "hat_gamma": hat_gamma,
                "empty_fraction_inner": float(aset.empty[z <= 1 / (1 + gamma)].float().mean()),
                "empty_fraction_outer": float(aset.empty[outer].float().mean()),
                "closed_form_outer_empty": hat_gamma == gamma,
            }
        )
    axes[0].set_ylabel("u")
    axes[0].legend(fontsize=7, loc="lower left")
    fig.suptitle("1D cart x' = x + u: stabilize ACS (paper Fig. 1)")
    fig.tight_layout()
    save_figure(fig, out / "cart1d_acs.png")
    return {"cases": rows, "figure": "cart1d_acs.png"}


def load_or_solve(
    problem: Problem, roots: list[Path], solver: SolverSettings, mode: str
) -> dict[str, GridValueFunction]:
    """The values of ``mode`` on ``problem.grid`` from the first root holding them all, else solved (in
    solve order, chained ones from the values they are chained to) into ``roots[-1]``."""
    classic = mode == "paper" and problem.num_targets == 1 and problem.forever_obstacle is not None
    names = selected_names(problem, resolve_mode(mode, problem).value_names(), classic)
    for root in roots:
        folder = root / problem.name
        if all((folder / f"{n}.npz").is_file() for n in names):
            values = {n: GridValueFunction.load(folder / f"{n}.npz") for n in names}
            if all(v.grid == problem.grid for v in values.values()):
                return values
    folder = roots[-1] / problem.name
    values = {}
    for n in names:
        path = folder / f"{n}.npz"
        values[n] = GridValueFunction.load(path) if path.is_file() else None
        if values[n] is None or values[n].grid != problem.grid:
            values[n] = solve_value(problem, n, solver, dependencies=values)
        values[n].save(path)
    return values


def ras_example(name: str, mode: str, args, out: Path, solver: SolverSettings) -> dict:
    problem = load_problem(name, QUICK_GRIDS.get(name) if args.quick else None)
    problem = dataclasses.replace(problem, rclvf_offset=OFFSETS[name])
    if args.quick and name in QUICK_CANDIDATES:
        cand = problem.candidate_grid()
        problem = dataclasses.replace(
            problem, candidates=type(cand)(cand.lo, cand.hi, QUICK_CANDIDATES[name], cand.periodic_dims)
        )
    values = load_or_solve(problem, [*args.values_root, out / "values"], solver, mode)
    a = values["rclvf"].meta.get("a")
    if OFFSETS[name] is not None and a is not None and not math.isclose(a, OFFSETS[name]):
        print(f"note: {name} rclvf has a = {a}, the script's choice is {OFFSETS[name]}")
    candidates = problem.candidate_grid()
    states = candidates.states(torch.float64).reshape(-1, problem.dynamics.state_dim)
    settings = PropagationSettings(mode=mode)
    start = time.perf_counter()
    try:
        im_level = compute_im_level(problem, values["rclvf"], settings.im_refine)
    except EmptyIMError as err:
        return {
            "problem": name,
            "mode": mode,
            "value_grid": list(problem.grid.shape),
            "candidates": list(candidates.shape),
            "rclvf_a": a,
            "no_im": str(err),
            "paper": PAPER[name],
        }
    track = {ns.name: ns.state for ns in problem.named_states}
    result = propagate(problem, values, states, settings=settings, track=track, im_level=im_level)
    seconds = time.perf_counter() - start
    fig = ras_figure(problem, result, candidates, values)
    save_figure(fig, out / f"{name}_{mode}.png")
    named = {}
    probe = states[:1]
    for ns in problem.named_states:
        successes = 0
        for seed in range(args.seeds):
            seeded = dataclasses.replace(settings, seed=seed)
            r = propagate(problem, values, probe, settings=seeded, track={ns.name: ns.state}, im_level=im_level)
            successes += r.trajectories[ns.name].reason == Reason.ACCEPTED
        optimal = dataclasses.replace(settings, sampling="value_optimal")
        opt = propagate(problem, values, probe, settings=optimal, track={ns.name: ns.state}, im_level=im_level)
        tr = result.trajectories[ns.name]
        named[ns.name] = {
            "state": list(ns.state),
            "paper": ns.expected,
            "ours": "success" if tr.reason == Reason.ACCEPTED else "failure",
            "reason": tr.reason.name,
            "end_time": tr.end_time,
            "success_rate_over_seeds": successes / args.seeds,
            "value_optimal": opt.trajectories[ns.name].reason.name,
        }
    row = {
        "problem": name,
        "mode": mode,
        "value_grid": list(problem.grid.shape),
        "candidates": list(candidates.shape),
        "iterations": result.iterations,
        "seconds": seconds,
        "accepted": int(result.accepted.sum()),
        "accepted_area": int(result.accepted.sum()) * candidates.cell_volume,
        "reasons": {k: v for k, v in result.reason_counts().items() if v},
        "im_level": result.im_level,
        "rclvf_a": values["rclvf"].meta.get("a"),
        "named": named,
        "paper": PAPER[name],
        "figure": f"{name}_{mode}.png",
    }
    if mode == "robust":
        gated, report = falsification_gate(problem, values, result, gate=GateSettings(scenario_runs=args.scenario_runs))
        row["gate"] = report.to_json()
        row["accepted_before_gate"] = row["accepted"]
        row["accepted"] = int(gated.accepted.sum())
        row["accepted_area"] = row["accepted"] * candidates.cell_volume
        result = gated
    if args.robustness_seeds > 0 and problem.dynamics.disturbance_dim > 0:
        robust = robustness_reruns(
            problem, values, states[result.accepted], settings=settings, seeds=range(args.robustness_seeds),
            im_level=im_level
        )
        row["robustness"] = robust.to_json()
    if "reach_avoid" in values and problem.num_targets == 1:
        ra = values["reach_avoid"].value(states, -problem.reach_horizon(1)) <= 0
        both = int((ra & result.accepted).sum())
        row["classic_ra"] = {
            "ra_states": int(ra.sum()),
            "ras_inside_ra": both,
            "ras_outside_ra": int(result.accepted.sum()) - both,
            "fraction_of_ra_covered": both / max(int(ra.sum()), 1),
        }
    return row


def table(rows: list[dict]) -> str:
    lines = [
        "| example | mode | candidates | iterations (paper) | seconds (paper) | accepted | area | named: ours / paper "
        "(success rate over seeds, value_optimal) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        if "no_im" in r:
            lines.append(
                f"| {r['problem']} | {r['mode']} | {'x'.join(map(str, r['candidates']))} | - | - "
                f"| no I_M: {r['no_im']} | | |"
            )
            continue
        named = "; ".join(
            f"{k} {v['ours']} ({v['reason']}) / {v['paper']} ({v['success_rate_over_seeds']:.0%}, {v['value_optimal']})"
            for k, v in r["named"].items()
        )
        p = r["paper"]
        lines.append(
            f"| {r['problem']} | {r['mode']} | {'x'.join(map(str, r['candidates']))} | {r['iterations']} "
            f"({p['iterations']}) | "
            f"{r['seconds']:.2f} ({p['seconds']}) | {r['accepted']} | {r['accepted_area']:.3f} | {named} |"
        )
    for r in rows:
        if "robustness" in r:
            rob = r["robustness"]
            runs = ", ".join(f"{run['policy']} seed {run['seed']}: {run['failed']}" for run in rob["runs"])
            lines.append(
                f"\n{r['problem']} ({r['mode']}) robustness: {rob['failed_in_any_run']} of {rob['states']} accepted "
                f"states fail in at least one re-run with another realised disturbance ({runs})."
            )
        if "classic_ra" in r:
            c = r["classic_ra"]
            lines.append(
                f"\n{r['problem']}: classic reach-avoid set {c['ra_states']} states; RAS inside it "
                f"{c['ras_inside_ra']} ({c['fraction_of_ra_covered']:.1%} of it), RAS outside it {c['ras_outside_ra']}."
            )
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="coarse grids (101^2 DI, 57^2x31 Dubins)")
    parser.add_argument("--out", type=Path, default=Path("outputs/reproduce"))
    parser.add_argument("--values-root", type=Path, nargs="*", default=[Path("outputs/grid")])
    parser.add_argument("--examples", nargs="+", default=["cart1d", *PAPER])
    parser.add_argument("--accuracy", default=None, help="solver accuracy (default: high if --quick, else very_high)")
    parser.add_argument("--seeds", type=int, default=5, help="control seeds for the named-trajectory success rate")
    parser.add_argument("--threads", type=int, default=1, help="torch threads in Algorithm 1")
    parser.add_argument("--modes", nargs="+", default=["paper", "robust"], choices=["paper", "robust"])
    parser.add_argument("--scenario-runs", type=int, default=2000, help="robust mode: the gate's scenario runs")
    parser.add_argument(
        "--robustness-seeds",
        type=int,
        default=3,
        help="disturbance seeds per policy (uniform, bang_bang) for re-running the accepted states of problems "
        "with a disturbance (0: skip)",
    )
    args = parser.parse_args()
    torch.set_num_threads(args.threads)  # this process's threads, as a tool's
    args.out.mkdir(parents=True, exist_ok=True)
    solver = SolverSettings(accuracy=args.accuracy or ("high" if args.quick else "very_high"))
    results: dict = {"quick": args.quick, "solver": solver.to_json(), "examples": {}}
    rows = []
    for name in args.examples:
        print(f"== {name}", flush=True)
        if name == "cart1d":
            results["examples"][name] = cart_figure(args.out, solver)
        else:
            for mode in args.modes:
                row = ras_example(name, mode, args, args.out, solver)
                rows.append(row)
                results["examples"][f"{name}_{mode}"] = row
                print(json.dumps(row, default=str)[:600], flush=True)
            continue
        print(json.dumps(results["examples"][name], default=str)[:600], flush=True)
    text = table(rows)
    print(text)
    with atomic_path(args.out / "table.md") as tmp:
        tmp.write_text(text)
    write_json_atomic(args.out / "results.json", results)


if __name__ == "__main__":
    main()
