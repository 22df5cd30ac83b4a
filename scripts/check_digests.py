"""Digests of what the tools compute, to show that a change of code layout changes no result.

    python scripts/check_digests.py                       # print the digests (JSON)
    python scripts/check_digests.py --save before.json    # ... and write them
    python scripts/check_digests.py --check before.json   # exit 1 when any digest differs

Runs the console tools in fresh processes (``python -m neural_ras.cli.<tool>``, one torch thread,
no compilation) on small grids: ``neural-ras-grid`` and ``neural-ras-ras`` for ``cart1d`` (41 nodes)
and ``paper_di1`` (41 x 41) in paper mode, and in robust mode (chained values, held-step margins, the
falsification gate) for ``cart1d_disturbed`` (201 nodes) and ``paper_di3`` (61 x 61); a tiny
``neural-ras-train`` run (the cart's ``reach_1``, 16 x 2 SIREN, 40 steps) and ``neural-ras-verify`` of
it. Each digest is a SHA-256 of the raw bytes of the result arrays (grid values and times; the RAS
set's acceptance, reasons and removal times) or of the verification metrics, so two code versions
agree exactly or not at all. Timings and paths are left out.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

GRID_CASES = {"cart1d": "[41]", "paper_di1": "[41,41]", "cart1d_disturbed": "[201]", "paper_di3": "[61,61]"}
COMMON = ["plot=false"]


def _tool(tool: str, args: list[str], cwd: Path) -> None:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MPLBACKEND": "Agg", "HYDRA_FULL_ERROR": "1"}
    cmd = [sys.executable, "-m", f"neural_ras.cli.{tool}", *args]
    done = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed ({done.returncode}):\n{done.stderr[-4000:]}")


def _array_digest(path: Path, keys: list[str]) -> str:
    sha = hashlib.sha256()
    with np.load(path, allow_pickle=False) as data:
        for key in keys:
            array = np.ascontiguousarray(data[key])
            sha.update(key.encode() + str(array.dtype).encode() + str(array.shape).encode() + array.tobytes())
    return sha.hexdigest()[:16]


def compute(work: Path) -> dict[str, str]:
    """Run every case in ``work`` and return name -> digest."""
    digests: dict[str, str] = {}
    for problem, shape in GRID_CASES.items():
        grid_dir = work / "grid" / problem
        _tool("grid", [f"problem={problem}", f"grid.shape={shape}", f"output_dir={grid_dir}", "runtime.compile=false",
                       "progress=false", *COMMON], work)
        for npz in sorted(grid_dir.glob("*.npz")):
            digests[f"grid/{problem}/{npz.stem}"] = _array_digest(npz, ["values", "times"])
        ras_dir = work / "ras" / problem
        _tool("ras", [f"problem={problem}", f"grid.shape={shape}", f"grid_dir={grid_dir}", f"output_dir={ras_dir}",
                      *COMMON], work)
        digests[f"ras/{problem}"] = _array_digest(ras_dir / "ras.npz", ["states", "accepted", "reason", "removal_time"])
    run = work / "train" / "cart1d_reach_1"
    _tool("train", ["problem=cart1d", "value=reach_1", "runtime.threads=1", "trainer.max_steps=40",
                    "trainer.val_check_interval=20", "model.width=16", "model.depth=2", "sampler.batch_size=256",
                    "sampler.curriculum_steps=20", "validation.grid_shape=[41]", "validation.accuracy=low",
                    f"output_dir={run}", *COMMON], work)
    verify_dir = work / "verify"
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MPLBACKEND": "Agg"}
    cmd = [sys.executable, "-m", "neural_ras.cli.verify", str(run), "grid_shape=[41]", "accuracy=low",
           f"output_dir={verify_dir}", "plot=false"]
    done = subprocess.run(cmd, cwd=work, env=env, capture_output=True, text=True)
    if done.returncode not in (0, 1):
        raise SystemExit(f"{' '.join(cmd)} failed ({done.returncode}):\n{done.stderr[-4000:]}")
    report = json.loads((verify_dir / "verification.json").read_text())
    metrics = {"summary": report["summary"], "slices": report["slices"], "level": report["level"]}
    digests["verify/cart1d_reach_1"] = hashlib.sha256(json.dumps(metrics, sort_keys=True).encode()).hexdigest()[:16]
    digests["verify/cart1d_reach_1/neural_values"] = _array_digest(verify_dir / "neural_values.npz", ["values"])
    return digests


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--save", type=Path, help="write the digests to this JSON file")
    parser.add_argument("--check", type=Path, help="compare with digests saved earlier; exit 1 on a difference")
    parser.add_argument("--work", type=Path, help="keep the tools' outputs here (default: a temporary folder)")
    args = parser.parse_args()
    if args.work is not None:
        args.work.mkdir(parents=True, exist_ok=True)
        digests = compute(args.work.resolve())
    else:
        with tempfile.TemporaryDirectory() as tmp:
            digests = compute(Path(tmp))
    print(json.dumps(digests, indent=2))
    if args.save is not None:
        args.save.write_text(json.dumps(digests, indent=2) + "\n")
    if args.check is not None:
        expected = json.loads(args.check.read_text())
        differ = sorted(k for k in expected.keys() | digests.keys() if expected.get(k) != digests.get(k))
        for key in differ:
            print(f"differs: {key}: expected {expected.get(key)}, got {digests.get(key)}", file=sys.stderr)
        sys.exit(1 if differ else 0)


if __name__ == "__main__":
    main()
