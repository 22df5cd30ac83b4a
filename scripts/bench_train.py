"""Train every shipped experiment config and measure it against ground truth.

    python scripts/bench_train.py                       # all experiments, writes bench_results/train.json
    python scripts/bench_train.py --only paper_di1_reach_1 --steps 2000
    python scripts/bench_train.py --only cart1d_rclvf --set sampler.batch_size=2048   # extra Hydra overrides

Ground truth: the 1D cart R-CLVF against its closed form (docs/architecture.md, "Closed forms") on ``|x| <= 0.9``; every
other value against a fine grid solve (``solve_value``, WENO5 + TVD-RK3, cached as npz under
``bench_results/refs``), which is also the run's validation reference. Prints a table (wall and CPU time
of ``trainer.fit`` and the worst case over the compared value-time slices) and writes it as
``<out>/train.md`` next to ``<out>/train.json`` (both atomically, through ``neural_ras.io``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import platform
import time
from datetime import datetime, timezone
from pathlib import Path

import torch
from hydra import compose, initialize_config_dir

from neural_ras.configs import config_dir
from neural_ras.grid.settings import SolverSettings
from neural_ras.ground_truth import solve_value
from neural_ras.io import atomic_path, write_json_atomic
from neural_ras.neural.runs import load_value_function
from neural_ras.problem import load_problem
from neural_ras.workflows.config_store import register
from neural_ras.workflows.train import train

# experiment -> (ground-truth grid shape, solver accuracy, targets {metric: (op, bound)}); the DI time budgets are
# "5 minutes of training on 2 CPU cores": wall seconds of trainer.fit with the config's threads (2 for the reach tube)
GROUND_TRUTH = {
    "cart1d_rclvf": (None, None, {"closed_form_max_error": ("<", 5e-3), "cpu_time_s": ("<", 120)}),
    "paper_di1_reach_1": (
        (201, 201),
        "very_high",
        {"iou": (">=", 0.995), "false_safe": ("<=", 1e-3), "max_error_band": ("<=", 0.01), "wall_time_s": ("<", 300)},
    ),
    "paper_di1_avoid_forever": ((201, 201), "very_high", {"iou": (">=", 0.995), "wall_time_s": ("<", 300)}),
    "paper_di1_rclvf": ((101, 101), "very_high", {"iou": (">=", 0.97)}),
    "paper_di3_rclvf": ((81, 81), "very_high", {"iou": (">=", 0.97)}),
    # the networks of DI problems 2 and 3's neural RAS sets (no targets of their own; measured and reported)
    **{
        f"paper_di{k}_{value}": ((201, 201), "very_high", {})
        for k in (2, 3)
        for value in ("reach_1", "reach_2", "avoid_forever")
    },
    "paper_di2_rclvf": ((101, 101), "very_high", {}),
    "paper_dubins_reach_2": ((71, 71, 36), "high", {"iou": (">=", 0.97), "false_safe": ("<=", 0.01)}),
    # the networks of the Dubins (|u| <= pi) neural RAS set, against the problem's grid (coarser grids lose the
    # R-CLVF's SRCIS)
    **{
        f"paper_dubins_pi_{value}": ((113, 113, 51), "very_high", {})
        for value in ("reach_1", "reach_2", "avoid_forever", "rclvf")
    },
}


def cart_rclvf_closed_form(z: torch.Tensor, gamma: float) -> torch.Tensor:
    """Converged 1D-cart R-CLVF with ``h = |x|`` for ``z = |x| < 1`` (docs/architecture.md, "Closed forms")."""
    k = (gamma / (1 + gamma)) ** gamma / (1 + gamma)
    return torch.where(z <= 1 / (1 + gamma), z, k * (1 - z) ** (-gamma))


def reference_file(experiment: str, problem_name: str, value: str, refs: Path, offset: float | None = None) -> Path:
    """Solve (once) and cache the ground-truth grid value of the experiment's value (an R-CLVF with the
    network's offset ``a`` when the run sets one)."""
    shape, accuracy, _ = GROUND_TRUTH[experiment]
    tag = "" if offset is None else f"_a{offset:.6g}"
    path = refs / f"{problem_name}_{value}_{'x'.join(map(str, shape))}_{accuracy}{tag}.npz"
    if not path.is_file():
        problem = load_problem(problem_name, {"shape": list(shape)})
        if offset is not None:
            problem = dataclasses.replace(problem, rclvf_offset=offset)
        start = time.perf_counter()
        gvf = solve_value(problem, value, SolverSettings(accuracy=accuracy))
        gvf.save(path)
        print(f"  ground truth {path.name}: {time.perf_counter() - start:.1f} s", flush=True)
    return path


def check(metrics: dict[str, float], targets: dict[str, tuple[str, float]]) -> dict[str, bool]:
    ops = {"<": float.__lt__, "<=": float.__le__, ">=": float.__ge__}
    return {k: bool(ops[op](float(metrics[k]), bound)) for k, (op, bound) in targets.items() if k in metrics}


def run_one(name: str, out: Path, refs: Path, extra: list[str]) -> dict:
    register()
    with initialize_config_dir(str(config_dir()), version_base="1.3"):
        cfg = compose("train", overrides=[f"experiment={name}", *extra])
    if name == "cart1d_rclvf":
        overrides = ["validation.reference=none"]
    else:
        offset = cfg.value_settings.rclvf_offset if cfg.value == "rclvf" else None
        path = reference_file(name, cfg.problem.name, cfg.value, refs, offset)
        overrides = ["validation.reference=file", f"validation.path={path}"]
    with initialize_config_dir(str(config_dir()), version_base="1.3"):
        cfg = compose(
            "train",
            overrides=[
                f"experiment={name}",
                "trainer.enable_progress_bar=false",
                f"output_dir={out / name}",
                *overrides,
                *extra,
            ],
        )
    load_start = os.getloadavg()[1]
    result = train(cfg)[0]
    metrics = {"wall_time_s": result.wall_time_s, "cpu_time_s": result.cpu_time_s, "steps": result.steps,
               "final_loss": result.final_loss,
               "samples_per_s": int(cfg.sampler.batch_size) * result.steps / result.wall_time_s,
               "cpu_ms_per_step": 1e3 * result.cpu_time_s / max(result.steps, 1)}
    if name == "cart1d_rclvf":
        vf = load_value_function(result.run_dir, which="last")
        x = torch.linspace(-0.9, 0.9, 1801, dtype=torch.float64).unsqueeze(-1)
        err = (vf.value(x, 0.0) - cart_rclvf_closed_form(x.abs().squeeze(-1), float(cfg.problem.gamma))).abs()
        metrics["closed_form_max_error"] = float(err.max())
        metrics["closed_form_mean_error"] = float(err.mean())
    else:
        metrics.update(result.metrics or {})
        report = json.loads((result.run_dir / "metrics.json").read_text())["verification"]
        metrics["level"] = report["level"]
        if "own_im" in report:  # an R-CLVF's own I_M: its level and its set against the grid's I_M
            own = report["own_im"]
            metrics.update(own_level=own["level"], own_iou=own.get("iou"))
    targets = GROUND_TRUTH[name][2]
    return {
        "experiment": name,
        "run_dir": str(result.run_dir),
        "metrics": metrics,
        "targets": {k: f"{op} {b:g}" for k, (op, b) in targets.items()},
        "met": check(metrics, targets),
        "load_average_5min": {"start": load_start, "end": os.getloadavg()[1]},
    }


def _fmt(metrics: dict, key: str, spec: str = ".4f") -> str:
    value = metrics.get(key)
    return format(value, spec) if isinstance(value, float) and math.isfinite(value) else "-"


def table(rows: list[dict]) -> str:
    lines = [
        "| experiment | steps | wall (s) | CPU (s) | CPU ms/step | samples/s | load (5 min) | IoU | false-safe "
        "| band err | level | other | targets met |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        m = r["metrics"]
        other = f"closed-form max err {m['closed_form_max_error']:.2e}" if "closed_form_max_error" in m else ""
        if "own_level" in m:
            own = f"own I_M level {_fmt(m, 'own_level', '.3f')}, IoU {_fmt(m, 'own_iou')}"
            other = own if m["own_level"] is not None else "no own I_M"
        met = ", ".join(f"{k} {'yes' if v else 'NO'}" for k, v in r["met"].items())
        load = r["load_average_5min"]
        lines.append(
            f"| {r['experiment']} | {m['steps']} | {m['wall_time_s']:.0f} | {m['cpu_time_s']:.0f} | "
            f"{m['cpu_ms_per_step']:.1f} | {m['samples_per_s']:.0f} | {load['start']:.1f}-{load['end']:.1f} | "
            f"{_fmt(m, 'iou')} | "
            f"{_fmt(m, 'false_safe', '.2%')} | {_fmt(m, 'max_error_band')} | {_fmt(m, 'level', '.3f')} | "
            f"{other} | {met} |"
        )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", nargs="*", default=list(GROUND_TRUTH), help="experiments to run")
    parser.add_argument("--steps", type=int, default=None, help="override trainer.max_steps (quick runs)")
    parser.add_argument("--out", type=Path, default=Path("bench_results"))
    parser.add_argument("--json", type=Path, default=None, help="JSON path (default <out>/train.json)")
    parser.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE",
                        help="extra Hydra overrides for every experiment, e.g. sampler.band_fraction=0.25")
    args = parser.parse_args()
    bad = [o for o in args.set if "=" not in o]
    if bad:
        raise SystemExit(f"--set expects KEY=VALUE overrides, got {bad}")
    unknown = sorted(set(args.only) - set(GROUND_TRUTH))
    if unknown:
        raise SystemExit(f"unknown experiments {unknown}; expected some of {sorted(GROUND_TRUTH)}")
    extra = ([] if args.steps is None else [f"trainer.max_steps={args.steps}"]) + list(args.set)
    rows: list[dict] = []
    for name in args.only:
        print(f"== {name}", flush=True)
        rows.append(run_one(name, args.out / "train_runs", args.out / "refs", extra))
        print(json.dumps(rows[-1]["metrics"], indent=None), flush=True)
        write_json(args, rows)
    print(table(rows))
    with atomic_path(args.out / "train.md") as tmp:
        tmp.write_text(table(rows) + "\n")


def write_json(args: argparse.Namespace, rows: list[dict]) -> None:
    """``<out>/train.json`` with the rows so far (rewritten after every experiment)."""
    command = "python scripts/bench_train.py --only " + " ".join(args.only)
    if args.steps is not None:
        command += f" --steps {args.steps}"
    if args.set:
        command += " --set " + " ".join(args.set)
    payload = {
        "date": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "machine": f"{platform.machine()}, {os.cpu_count()} CPU cores (shared), torch {torch.__version__}, "
                   "intra-op threads as each experiment config (or --set threads=...) says",
        "command": command,
        "results": rows,
    }
    write_json_atomic(args.json or args.out / "train.json", payload)


if __name__ == "__main__":
    main()
