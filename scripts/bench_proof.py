"""Sound mode against robust mode's gated set, on the same grid values: a table and JSON.

    python scripts/bench_proof.py [--cases cart di3 dubins] [--out proof.json] [--work DIR]
        [--dubins-values DIR --dubins-robust DIR]

Each case runs the tools as a user would, in fresh processes (wall seconds and peak RSS of each):

* ``cart``: ``neural-ras-grid problem=cart1d_disturbed value_set=robust solver.control_reserve=0
  solver.chain_margin_cells=0`` (the values of the full control box, whose RAS set has a closed form), then
  ``neural-ras-ras`` in robust mode and in sound mode (the proof's defaults); the proven interval against the
  closed form, in grid cells;
* ``di3``: ``neural-ras-grid problem=paper_di3 value_set=robust grid.shape=[201,201]``, then both modes on
  ``candidates.shape=[101,101]`` (sound: the proof's defaults);
* ``dubins``: ``paper_dubins_pi``'s robust values and its robust run from ``--dubins-values`` and
  ``--dubins-robust`` (``scripts/bench_scale.py``'s, which take about 20 minutes), else both solved here; then
  sound mode on the same values and candidates.

A sound run that proves nothing exits 1 with the reason, which the table shows. The comparison: proven
states, gated states, the share of the gated set proven, the IoU, and proven states outside the gated set.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

import matplotlib
import numpy as np

from neural_ras.domain import Grid
from neural_ras.plotting.figures import save_figure
from neural_ras.plotting.proof import proof_figure
from neural_ras.problem import load_problem

matplotlib.use("Agg")
sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_scale import _commit, _measured

CART_VALUES = ["solver.control_reserve=0", "solver.chain_margin_cells=0"]


def _tool(tool: str, args: list[str], work: Path, codes: tuple[int, ...] = (0,)) -> dict[str, Any]:
    return _measured([sys.executable, "-m", f"neural_ras.cli.{tool}", *args], work, codes)


def _compare(sound: Path, robust: Path) -> dict[str, Any]:
    proven = np.load(sound / "ras.npz")["accepted"]
    gated = np.load(robust / "ras.npz")["accepted"]
    both = int((proven & gated).sum())
    return {"proven": int(proven.sum()), "gated": int(gated.sum()), "share": both / max(1, int(gated.sum())),
            "iou": both / max(1, int((proven | gated).sum())), "proven_not_gated": int((proven & ~gated).sum())}


def _sound(problem: str, grid_dir: Path, out: Path, args: list[str], work: Path) -> dict[str, Any]:
    run = _tool("ras", [f"problem={problem}", f"grid_dir={grid_dir}", f"output_dir={out}", "ras.mode=sound", *args],
                work, codes=(0, 1))
    report = json.loads((out / "report.json").read_text())
    return {"sound_s": run["wall_s"], "sound_peak_rss_mib": run["peak_rss_mib"], "proof_s": report["proof"]["seconds"],
            "reason": report["proof"]["reason"], "im_level": report["proof"]["im_level"],
            "l_star": report["proof"]["l_star"], "delta": report["proof"]["delta"],
            "cells_per_step": report["proof"]["cells_per_step"], "exit": run["rc"]}


def _gate_seconds(robust: Path) -> float | None:
    """The gate's seconds in the robust run in ``robust`` (None without a gate)."""
    report = json.loads((robust / "report.json").read_text())
    return (report.get("gate") or {}).get("seconds")


def _robust(problem: str, grid_dir: Path, out: Path, args: list[str], work: Path) -> dict[str, Any]:
    run = _tool("ras", [f"problem={problem}", f"grid_dir={grid_dir}", f"output_dir={out}", "ras.mode=robust", *args],
                work)
    return {"robust_s": run["wall_s"], "robust_peak_rss_mib": run["peak_rss_mib"], "gate_s": _gate_seconds(out)}


def _closed_form_gap(sound: Path) -> dict[str, Any]:
    """The cart's proven interval against its closed-form RAS set, in grid cells (negative: outside)."""
    c = 0.7

    def tube(a: float, b: float, tau: float) -> tuple[float, float]:
        return (a + c) * math.exp(-tau) - c, (b - c) * math.exp(-tau) + c

    hi2 = tube(-0.35, -0.05, 1.0)[1]
    lo, hi = tube(0.15, min(0.45, hi2), 0.5)
    data = np.load(sound / "ras.npz")
    x = data["states"][data["accepted"], 0]
    h = 4.0 / (int(data["candidate_shape"][0]) - 1)
    return {"closed_form": [lo, hi], "proven_interval": [float(x.min()), float(x.max())] if x.size else None,
            "gap_cells": [(float(x.min()) - lo) / h, (hi - float(x.max())) / h] if x.size else None}


PROBLEMS = {"cart": ("cart1d_disturbed", None), "di3": ("paper_di3", [201, 201]), "dubins": ("paper_dubins_pi", None)}


def figure(name: str, sound: Path, robust: Path) -> Path:
    """``<sound>/compare.png``: the proven set against the gated one."""
    problem_name, shape = PROBLEMS[name]
    problem = load_problem(problem_name, {"shape": shape} if shape else None)
    ras, gated = np.load(sound / "ras.npz"), np.load(robust / "ras.npz")["accepted"]
    shape = [int(s) for s in ras["candidate_shape"]]
    base = problem.candidate_grid()
    candidates = Grid(base.lo, base.hi, shape, base.periodic_dims)
    path = sound / "compare.png"
    save_figure(proof_figure(problem, candidates, ras["states"], ras["accepted"], reference=gated,
                             title=f"{problem_name}: proven against robust mode's gated set"), path)
    return path


def case(name: str, work: Path, dubins_values: Path | None, dubins_robust: Path | None) -> dict[str, Any]:
    """One case's row (module docstring)."""
    folder = work / name
    if name == "cart":
        grid_dir = folder / "grid"
        grid = _tool("grid", ["problem=cart1d_disturbed", "value_set=robust", f"output_dir={grid_dir}",
                              "progress=false", "plot=false", *CART_VALUES], work)
        robust = _robust("cart1d_disturbed", grid_dir, folder / "robust", [*CART_VALUES, "plot=false"], work)
        sound = _sound("cart1d_disturbed", grid_dir, folder / "sound", CART_VALUES, work)
        extra = _closed_form_gap(folder / "sound")
    elif name == "di3":
        grid_dir, sizes = folder / "grid", ["grid.shape=[201,201]", "candidates.shape=[101,101]"]
        grid = _tool("grid", ["problem=paper_di3", "value_set=robust", f"output_dir={grid_dir}", "progress=false",
                              "plot=false", sizes[0]], work)
        robust = _robust("paper_di3", grid_dir, folder / "robust", [*sizes, "plot=false"], work)
        sound = _sound("paper_di3", grid_dir, folder / "sound", sizes, work)
        extra = {}
    else:
        grid_dir, robust_dir = dubins_values or folder / "grid", dubins_robust or folder / "robust"
        grid, robust = {}, {}
        if dubins_values is None:
            grid = _tool("grid", ["problem=paper_dubins_pi", "value_set=robust", f"output_dir={grid_dir}",
                                  "progress=false", "plot=false"], work)
        if dubins_robust is None:
            robust = _robust("paper_dubins_pi", grid_dir, robust_dir, ["plot=false"], work)
        else:  # the reused run's gate, timed when it ran
            robust = {"gate_s": _gate_seconds(robust_dir)}
        sound = _sound("paper_dubins_pi", grid_dir, folder / "sound", [], work)
        extra = {}
    robust_dir = dubins_robust if name == "dubins" and dubins_robust is not None else folder / "robust"
    extra["figure"] = str(figure(name, folder / "sound", robust_dir))
    return {"case": name, "grid_s": grid.get("wall_s"), **robust, **sound, **_compare(folder / "sound", robust_dir),
            **extra}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", nargs="+", default=["cart", "di3", "dubins"], choices=["cart", "di3", "dubins"])
    parser.add_argument("--work", type=Path, default=Path("bench_proof_work"))
    parser.add_argument("--out", type=Path, default=Path("bench_proof.json"))
    parser.add_argument("--dubins-values", type=Path)
    parser.add_argument("--dubins-robust", type=Path)
    args = parser.parse_args(argv)
    args.work.mkdir(parents=True, exist_ok=True)
    rows = [case(name, args.work.resolve(), args.dubins_values, args.dubins_robust) for name in args.cases]
    print(f"{'case':8} {'proven':>7} {'gated':>7} {'share':>6} {'IoU':>6} {'proof s':>8} {'gate s':>7} "
          f"{'sound s':>8} {'RSS MiB':>8}  reason")
    for row in rows:
        gate = row.get("gate_s")
        print(f"{row['case']:8} {row['proven']:7d} {row['gated']:7d} {row['share']:6.3f} {row['iou']:6.3f} "
              f"{row['proof_s']:8.1f} {gate if gate is None else round(gate, 1)!s:>7} {row['sound_s']:8.1f} "
              f"{row['sound_peak_rss_mib']:8.0f}  {row['reason'] or '-'}")
    args.out.write_text(json.dumps({"commit": _commit(), "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
