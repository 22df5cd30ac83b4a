"""``neural-ras-verify RUN_DIR [key=value ...]``: a trained value network against its grid ground truth.

    neural-ras-verify outputs/train/paper_di1/reach_1/<date>
    neural-ras-verify RUN_DIR grid_shape=[101,101] accuracy=medium
    neural-ras-verify RUN_DIR reference=file path=outputs/grid/paper_di1/reach_1.npz
    neural-ras-verify RUN_DIR gates.max_false_safe=0.001 gates.min_iou=0.99 gates.max_error=0.05

``RUN_DIR`` is positional (a ``neural-ras-train`` run folder of one value); the options are
:class:`~neural_ras.workflows.verify.VerifySettings`' (``conf/verify.yaml`` documents them), composed
by Hydra's compose API with the ``key=value`` overrides of the other tools (an unknown key, a value of
the wrong type or a renamed key is refused before the run is read). Writes into ``output_dir`` (default
``RUN_DIR/verify``), each file through a temporary file: ``verification.json`` (per-slice and worst-case
metrics, the gates and their outcome), ``neural_values.npz`` (the network on the reference grid, in
``neural-ras-grid``'s npz layout: ``values (frames, *shape)`` at ascending value ``times``, ``axis_0..``,
``meta`` JSON, ...) and ``figures/<value>.png``. See :mod:`neural_ras.workflows.verify`.

Exit codes: 0 every gate passed, 1 a gate failed (each failure printed), 2 bad input (a missing,
truncated or mismatched config, checkpoint or grid file, a bad or renamed option, an output folder that
cannot be written, or a reference that leaves nothing to compare; one line naming it), 3 an internal error.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from collections.abc import Sequence
from typing import TYPE_CHECKING, NoReturn

import matplotlib

from neural_ras.cli.errors import EXIT_BAD_INPUT, EXIT_FAILED, EXIT_OK, run_tool
from neural_ras.configs import config_dir

if TYPE_CHECKING:
    from neural_ras.workflows.verify import VerifySettings


def build_settings(overrides: Sequence[str]) -> VerifySettings:
    """``conf/verify.yaml`` composed by Hydra with ``key=value`` overrides, as
    :class:`~neural_ras.workflows.verify.VerifySettings` (a renamed key is refused first, naming the new one)."""
    from hydra import compose, initialize_config_dir

    from neural_ras.configs import section
    from neural_ras.workflows.config_store import check_renamed, register
    from neural_ras.workflows.verify import VerifySettings

    check_renamed("verify", overrides)
    register()
    with initialize_config_dir(config_dir=str(config_dir()), version_base="1.3"):
        cfg = compose("verify", overrides=list(overrides))
    return section(VerifySettings, "verify", cfg)


def _verify(run_dir: str, overrides: Sequence[str]) -> int:
    """Verify, write the outputs and report; returns the exit code (0 passed, 1 a gate failed)."""
    from neural_ras.cli.runtime import build_runtime
    from neural_ras.workflows.verify import verify_run, write_outputs

    settings = build_settings(overrides)
    settings = dataclasses.replace(settings, runtime=build_runtime(dataclasses.asdict(settings.runtime), None))
    result = verify_run(run_dir, settings)
    paths = write_outputs(result, settings.output_folder(run_dir), plot=settings.plot)
    report = result.to_json()
    print(f"{result.problem.name} {result.name}: " + json.dumps(report["summary"]))
    if "own_im" in report:
        print("own I_M: " + json.dumps(report["own_im"]))
    print(f"wrote {', '.join(str(p) for p in paths.values())}")
    for failure in result.failures:
        print(f"gate failed: {failure}", file=sys.stderr)
    return EXIT_FAILED if result.failures else EXIT_OK


class _Parser(argparse.ArgumentParser):
    """argparse with the tools' one-line errors: ``neural-ras-verify: error: ... (usage: ...)``, exit code 2."""

    def error(self, message: str) -> NoReturn:
        usage = " ".join(self.format_usage().split()).removeprefix("usage: ")
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: error: {message} (usage: {usage})\n")


def main(argv: Sequence[str] | None = None) -> None:
    """Console entry point: exits with 0 (passed), 1 (a gate failed), 2 (bad input) or 3 (an internal
    error; :mod:`neural_ras.cli.errors`)."""
    from neural_ras.workflows.verify import VerifySettings

    options = ", ".join(f.name for f in dataclasses.fields(VerifySettings))
    parser = _Parser(
        prog="neural-ras-verify",
        description="Compare a trained neural-ras-train run with its grid ground truth; gate on the metrics.",
        epilog=f"Options (key=value, conf/verify.yaml): {options}. Exit codes: 0 passed, 1 a gate failed, "
        "2 bad input, 3 an internal error.",
    )
    parser.add_argument("run_dir", metavar="RUN_DIR", help="a neural-ras-train run folder (config.yaml + checkpoints/)")
    parser.add_argument("overrides", metavar="key=value", nargs="*", default=[],
                        help="overrides of conf/verify.yaml (Hydra's syntax)")
    args = parser.parse_args(argv)
    matplotlib.use("Agg")
    run_tool("neural-ras-verify", lambda: _verify(args.run_dir, args.overrides))


if __name__ == "__main__":
    main()
