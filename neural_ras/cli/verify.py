"""``neural-ras-verify RUN_DIR [key=value ...]``: a trained value network against its grid ground truth.

    neural-ras-verify outputs/train/paper_di1/reach_1/<date>
    neural-ras-verify RUN_DIR grid_shape=[101,101] accuracy=medium
    neural-ras-verify RUN_DIR grid_values=outputs/grid/paper_di1/reach_1.npz
    neural-ras-verify RUN_DIR gates.max_false_safe=0.001 gates.min_iou=0.99 gates.max_error=0.05

``RUN_DIR`` is positional (a ``neural-ras-train`` run folder of one value); the options are the
keys of ``conf/verify.yaml``, overridden with the ``key=value`` syntax of the other tools. Writes
into ``output_dir`` (default ``RUN_DIR/verify``), each file through a temporary file:
``verification.json`` (per-slice and worst-case metrics, the gates and their outcome),
``neural_values.npz`` (the network on the reference grid, in ``neural-ras-grid``'s npz layout:
``values (frames, *shape)`` at ascending value ``times``, ``axis_0..``, ``meta`` JSON, ...) and
``figures/<value>.png``. See :mod:`neural_ras.workflows.verify`.

Exit codes: 0 every gate passed, 1 a gate failed (each failure printed), 2 bad input (a missing,
truncated or mismatched config, checkpoint or grid file, or a bad option; the message names it).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence

import matplotlib
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from neural_ras.configs import config_dir

EXIT_PASSED, EXIT_GATE_FAILED, EXIT_BAD_INPUT = 0, 1, 2


def build_config(overrides: Sequence[str]) -> DictConfig:
    """``conf/verify.yaml`` with ``key=value`` overrides (an unknown key is an error)."""
    base = OmegaConf.load(config_dir() / "verify.yaml")
    OmegaConf.set_struct(base, True)
    bad = [o for o in overrides if "=" not in o]
    if bad:
        raise ValueError(f"overrides must be key=value, got {bad}")
    return OmegaConf.merge(base, OmegaConf.from_dotlist(list(overrides)))


def main(argv: Sequence[str] | None = None) -> None:
    """Console entry point: exits with 0 (passed), 1 (a gate failed) or 2 (bad input)."""
    parser = argparse.ArgumentParser(
        prog="neural-ras-verify",
        description="Compare a trained neural-ras-train run with its grid ground truth; gate on the metrics.",
        epilog="Options (key=value): " + ", ".join(OmegaConf.load(config_dir() / "verify.yaml").keys())
        + ". Exit codes: 0 passed, 1 a gate failed, 2 bad input.",
    )
    parser.add_argument("run_dir", help="a neural-ras-train run folder (config.yaml + checkpoints/)")
    parser.add_argument("overrides", nargs="*", help="key=value overrides of conf/verify.yaml")
    args = parser.parse_args(argv)
    matplotlib.use("Agg")
    from neural_ras.neural.runs import RunInputError
    from neural_ras.workflows.verify import verify_run, write_outputs

    try:
        cfg = build_config(args.overrides)
        result = verify_run(
            args.run_dir,
            grid_values=cfg.grid_values,
            grid_shape=None if cfg.grid_shape is None else [int(s) for s in cfg.grid_shape],
            accuracy=str(cfg.accuracy),
            slices=int(cfg.slices),
            band=float(cfg.band),
            level=cfg.level,
            which=str(cfg.checkpoint),
            gates=OmegaConf.to_container(cfg.gates),
        )
    except (RunInputError, ValueError, OmegaConfBaseException) as err:
        print(f"neural-ras-verify: error: {err}", file=sys.stderr)
        sys.exit(EXIT_BAD_INPUT)
    out = cfg.output_dir or f"{args.run_dir}/verify"
    paths = write_outputs(result, out, plot=bool(cfg.plot))
    summary = result.to_json()["summary"]
    print(f"{result.problem.name} {result.name}: " + json.dumps(summary))
    print(f"wrote {', '.join(str(p) for p in paths.values())}")
    for failure in result.failures:
        print(f"gate failed: {failure}", file=sys.stderr)
    sys.exit(EXIT_GATE_FAILED if result.failures else EXIT_PASSED)


if __name__ == "__main__":
    main()
