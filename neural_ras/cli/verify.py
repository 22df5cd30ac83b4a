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
truncated or mismatched config, checkpoint or grid file, a bad option, an output folder that cannot be
written, or a reference that leaves nothing to compare; one line naming it), 3 an internal error.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence

import matplotlib
from omegaconf import DictConfig, OmegaConf

from neural_ras.cli.errors import EXIT_FAILED, EXIT_OK, run_tool
from neural_ras.configs import config_dir, to_plain


def build_config(overrides: Sequence[str]) -> DictConfig:
    """``conf/verify.yaml`` with ``key=value`` overrides (an unknown key is an error)."""
    base = OmegaConf.load(config_dir() / "verify.yaml")
    OmegaConf.set_struct(base, True)
    bad = [o for o in overrides if "=" not in o]
    if bad:
        raise ValueError(f"overrides must be key=value, got {bad}")
    return OmegaConf.merge(base, OmegaConf.from_dotlist(list(overrides)))


def _verify(run_dir: str, overrides: Sequence[str]) -> int:
    """Verify, write the outputs and report; returns the exit code (0 passed, 1 a gate failed)."""
    from neural_ras.workflows.verify import verify_run, write_outputs

    cfg = build_config(overrides)
    if not isinstance(cfg.plot, bool):
        raise ValueError(f"plot must be true or false, got {cfg.plot!r}")
    out = cfg.output_dir or f"{run_dir}/verify"
    result = verify_run(
        run_dir,
        grid_values=cfg.grid_values,
        grid_shape=to_plain(cfg.grid_shape),
        accuracy=cfg.accuracy,
        slices=cfg.slices,
        band=cfg.band,
        level=cfg.level,
        which=cfg.checkpoint,
        gates=to_plain(cfg.gates),
        output_dir=out,
    )
    paths = write_outputs(result, out, plot=cfg.plot)
    report = result.to_json()
    print(f"{result.problem.name} {result.name}: " + json.dumps(report["summary"]))
    if "own_im" in report:
        print("own I_M: " + json.dumps(report["own_im"]))
    print(f"wrote {', '.join(str(p) for p in paths.values())}")
    for failure in result.failures:
        print(f"gate failed: {failure}", file=sys.stderr)
    return EXIT_FAILED if result.failures else EXIT_OK


def main(argv: Sequence[str] | None = None) -> None:
    """Console entry point: exits with 0 (passed), 1 (a gate failed), 2 (bad input) or 3 (an internal
    error; :mod:`neural_ras.cli.errors`)."""
    parser = argparse.ArgumentParser(
        prog="neural-ras-verify",
        description="Compare a trained neural-ras-train run with its grid ground truth; gate on the metrics.",
        epilog="Options (key=value): " + ", ".join(OmegaConf.load(config_dir() / "verify.yaml").keys())
        + ". Exit codes: 0 passed, 1 a gate failed, 2 bad input, 3 an internal error.",
    )
    parser.add_argument("run_dir", help="a neural-ras-train run folder (config.yaml + checkpoints/)")
    parser.add_argument("overrides", nargs="*", help="key=value overrides of conf/verify.yaml")
    args = parser.parse_args(argv)
    matplotlib.use("Agg")
    run_tool("neural-ras-verify", lambda: _verify(args.run_dir, args.overrides))


if __name__ == "__main__":
    main()
