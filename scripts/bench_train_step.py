"""Throughput of the training step (collocation points, residual, backward, optimiser step) per shipped experiment.

    python scripts/bench_train_step.py                                   # DI reach tube and Dubins reach_2
    python scripts/bench_train_step.py --experiments paper_di1_reach_1 --variants autograd reverse --rounds 3
    python scripts/bench_train_step.py --variants reverse compiled=train_step.compile=true --steps 200

Each (experiment, variant) runs in a fresh subprocess, the variants of a round back to back and the
rounds one after another, so their ratios hold on a shared machine even where the absolute numbers do
not. A variant is a name (``autograd``, ``reverse``, ``forward``: ``train_step.derivatives``) or
``NAME=KEY=VALUE[,KEY=VALUE...]`` (Hydra overrides of the experiment). The step is
:meth:`ValueFunctionModule.loss_at` plus the backward pass and a fused Adam step, without Lightning,
validation, logging or checkpoints. Reported per run: the first ``--warmup`` steps' seconds (with
``train_step.compile`` the compile time), then over ``--steps`` steps the wall and CPU milliseconds per
step, samples per second (the batch over the wall time of a step, and over its CPU time) and the
1-minute load average at the start and the end. Writes ``<out>/train_step.json``.

The ceiling: one step is run again under :mod:`torch.profiler` with ``with_flops``, which counts the matrix
products' floating-point operations (forward, derivatives and backward; the sines and other elementwise
work are not counted), and the same process times a ``batch x width x width`` float32 matrix
product, the step's largest kernel. "matmul GFLOP/s" is the step's counted work over its wall time,
"product's GFLOP/s" that product's rate: their ratio bounds what any rewrite of the step on this core can
gain while it still does the same products.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

from neural_ras.io import write_json_atomic

DEFAULT_EXPERIMENTS = ["paper_di1_reach_1", "paper_dubins_pi_reach_2"]
NAMED = {mode: [f"train_step.derivatives={mode}"] for mode in ("autograd", "reverse", "forward")}


def parse_variant(text: str) -> tuple[str, list[str]]:
    """``reverse`` or ``NAME=KEY=VALUE,KEY=VALUE`` -> (name, Hydra overrides)."""
    if text in NAMED:
        return text, NAMED[text]
    name, sep, overrides = text.partition("=")
    if not sep or "=" not in overrides:
        raise SystemExit(f"variant {text!r}: expected one of {sorted(NAMED)} or NAME=KEY=VALUE[,KEY=VALUE...]")
    return name, overrides.split(",")


def child(experiment: str, overrides: list[str], threads: int, warmup: int, steps: int) -> dict:
    """Build the experiment's module as ``neural-ras-train`` does and time its training steps."""
    import torch
    from hydra import compose, initialize_config_dir

    from neural_ras.configs import config_dir, to_plain
    from neural_ras.neural.module import ValueFunctionModule
    from neural_ras.workflows.config_store import register

    torch.set_num_threads(threads)
    register()
    with initialize_config_dir(str(config_dir()), version_base="1.3"):
        cfg = compose("train", overrides=[f"experiment={experiment}", *overrides])
    settings = to_plain(cfg.value_settings)
    if cfg.value == "rclvf" and settings["rclvf_offset"] is None and cfg.problem.get("rclvf_offset") is None:
        settings["rclvf_offset"] = 0.25  # a placeholder: the offset does not change the cost of a step
    torch.manual_seed(int(cfg.seed))
    module = ValueFunctionModule(
        problem=to_plain(cfg.problem), value=str(cfg.value), model=to_plain(cfg.model), value_settings=settings,
        sampler=to_plain(cfg.sampler), optim=to_plain(cfg.optim), loss=to_plain(cfg.loss),
        train_step=to_plain(cfg.train_step),
    )
    opt = torch.optim.Adam(module.parameters(), lr=float(cfg.optim.lr), fused=True)
    step_at = int(cfg.sampler.curriculum_steps)  # a step at the full horizon

    def run(first: int, count: int) -> None:
        for step in range(first, first + count):
            loss = module.loss_at(step_at + step)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()

    load_start = os.getloadavg()[0]
    start = time.perf_counter()
    run(0, warmup)
    warm_s = time.perf_counter() - start
    wall0, cpu0 = time.perf_counter(), time.process_time()
    run(warmup, steps)
    wall, cpu = (time.perf_counter() - wall0) / steps, (time.process_time() - cpu0) / steps
    batch = int(cfg.sampler.batch_size)
    with torch.profiler.profile(activities=[torch.profiler.ProfilerActivity.CPU], with_flops=True) as prof:
        run(warmup + steps, 1)
    step_flops = sum(event.flops for event in prof.key_averages() if event.flops)
    return {**ceiling(batch, int(cfg.model.width), step_flops, wall),
            "experiment": experiment, "overrides": overrides, "threads": threads, "batch_size": batch,
            "warmup_steps": warmup, "warmup_s": warm_s, "steps": steps, "wall_ms_per_step": 1e3 * wall,
            "cpu_ms_per_step": 1e3 * cpu, "samples_per_s_wall": batch / wall, "samples_per_s_cpu": batch / cpu,
            "load_1min": {"start": load_start, "end": os.getloadavg()[0]}}


def ceiling(batch: int, width: int, step_flops: int, wall_s: float, repeats: int = 50) -> dict:
    """The step's counted matrix-product work and rate against a ``batch x width x width`` float32 product's."""
    import torch

    a, b = torch.randn(batch, width), torch.randn(width, width)
    for _ in range(5):
        a @ b
    start = time.perf_counter()
    for _ in range(repeats):
        a @ b
    product_rate = 2 * batch * width * width * repeats / (time.perf_counter() - start)
    return {"matmul_gflop_per_step": step_flops / 1e9, "matmul_gflops": step_flops / wall_s / 1e9,
            "product_gflops": product_rate / 1e9}


def measure(experiment: str, name: str, overrides: list[str], args: argparse.Namespace) -> dict:
    cmd = [sys.executable, __file__, "--child", experiment, "--threads", str(args.threads), "--warmup",
           str(args.warmup), "--steps", str(args.steps), "--overrides", *overrides]
    env = {**os.environ, "OMP_NUM_THREADS": str(args.threads)}
    done = subprocess.run(cmd, capture_output=True, text=True, env=env)
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed:\n{done.stderr[-3000:]}")
    row = json.loads(done.stdout.strip().splitlines()[-1])
    row["variant"] = name
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--experiments", nargs="*", default=DEFAULT_EXPERIMENTS)
    parser.add_argument("--variants", nargs="*", default=["autograd", "reverse", "forward"])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--warmup", type=int, default=5, help="untimed first steps (compilation happens here)")
    parser.add_argument("--steps", type=int, default=50, help="timed steps per run")
    parser.add_argument("--rounds", type=int, default=2, help="rounds of every variant back to back")
    parser.add_argument("--out", type=Path, default=Path("bench_results"))
    parser.add_argument("--child", default=None, help=argparse.SUPPRESS)
    parser.add_argument("--overrides", nargs="*", default=[], help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child is not None:
        print(json.dumps(child(args.child, args.overrides, args.threads, args.warmup, args.steps)))
        return
    variants = [parse_variant(v) for v in args.variants]
    rows = []
    print("| experiment | variant | round | warm-up s | wall ms/step | CPU ms/step | samples/s (wall) | "
          "samples/s (CPU) | matmul GFLOP/s | product's GFLOP/s | load 1 min |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for experiment in args.experiments:
        for k in range(args.rounds):
            for name, overrides in variants:
                r = measure(experiment, name, overrides, args)
                r["round"] = k
                rows.append(r)
                load = r["load_1min"]
                print(f"| {experiment} | {name} | {k} | {r['warmup_s']:.1f} | {r['wall_ms_per_step']:.1f} | "
                      f"{r['cpu_ms_per_step']:.1f} | {r['samples_per_s_wall']:.0f} | {r['samples_per_s_cpu']:.0f} | "
                      f"{r['matmul_gflops']:.1f} | {r['product_gflops']:.1f} | {load['start']:.1f}-{load['end']:.1f} |",
                      flush=True)
    payload = {"date": datetime.now(timezone.utc).isoformat(timespec="seconds"),
               "machine": f"{platform.machine()}, {os.cpu_count()} CPU cores, {args.threads} thread(s)",
               "command": " ".join(["python", "scripts/bench_train_step.py", *sys.argv[1:]]), "results": rows}
    write_json_atomic(args.out / "train_step.json", payload)


if __name__ == "__main__":
    main()
