"""``neural-ras-verify``'s recipe: a trained run against its grid ground truth: load, compare slice by
slice, gate, write (:func:`verify_run`, :func:`write_outputs`), with the tool's settings
(:class:`VerifySettings`: the :class:`~neural_ras.neural.reference_options.ReferenceSettings` that
training's validation uses too, the checkpoint, the output folder, the figure and the gates).

:func:`verify_run` loads a ``neural-ras-train`` run folder (``config.yaml`` + a checkpoint, nothing
else), gets the grid value of the same name -- solved with :func:`neural_ras.ground_truth.solve_value`
on the run's problem (optionally on a coarser ``grid_shape``) or, with ``reference=file``, loaded from
the ``neural-ras-grid`` npz at ``path`` -- and compares the network with it at the reference nodes, per
value-time slice (:mod:`neural_ras.metrics`: value MSE, max error where ``|V_grid - level| < band``, sign
agreement, IoU, false-safe and false-unsafe shares). Levels: 0 for reach and avoid sets; for the
R-CLVF (``level='auto'``) the grid's ``I_M`` level (largest level clear of the forever obstacle).

Signs: ``V <= level`` is the good set; *false safe* = the network claims good where the grid
says not (the dangerous error). Value time ``t <= 0``; slices ascend from ``-T`` to 0.

Bad input (missing, unreadable or mismatched config, checkpoint or grid file) raises
:class:`~neural_ras.neural.runs.RunInputError` naming the file and what was expected, before any long work.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import torch
from omegaconf import DictConfig

from neural_ras.configs import section
from neural_ras.grid.value_function import GridValueFunction
from neural_ras.ground_truth import fingerprint_differences, value_fingerprint
from neural_ras.io import check_creatable, json_ready, write_json_atomic
from neural_ras.metrics import GridReference, VerificationReport, compare_on_reference
from neural_ras.neural.checkpoints import check_checkpoint_name
from neural_ras.neural.options import check_flag
from neural_ras.neural.reference_options import ReferenceSettings
from neural_ras.neural.runs import RunInputError, load_run
from neural_ras.problem import Problem
from neural_ras.runtime import Runtime
from neural_ras.validation import check_number
from neural_ras.workflows.references import build_reference, reference_file, value_settings_for, with_own_im

GATES: dict[str, tuple[str, str]] = {
    "max_false_safe": ("false_safe", "max"),
    "max_false_unsafe": ("false_unsafe", "max"),
    "min_iou": ("iou", "min"),
    "min_sign_agreement": ("sign_agreement", "min"),
    "max_error": ("max_error_band", "max"),
    "max_mse": ("mse", "max"),
}
"""Gate name -> (summary metric, whether the gate is an upper ``max`` or lower ``min`` bound)."""


@dataclass(frozen=True)
class GateBounds:
    """Bounds on the worst slice's metrics (:data:`GATES`); null: not checked."""

    max_false_safe: float | None = None
    max_false_unsafe: float | None = None
    min_iou: float | None = None
    min_sign_agreement: float | None = None
    max_error: float | None = None
    max_mse: float | None = None

    def __post_init__(self) -> None:
        for gate in GATES:
            check_number(f"gates.{gate}", getattr(self, gate), allow_none=True)


assert tuple(f.name for f in dataclasses.fields(GateBounds)) == tuple(GATES), "GateBounds must list every gate"


@dataclass(frozen=True)
class VerifySettings(ReferenceSettings):
    """``neural-ras-verify``'s options (its config's top level): the :class:`ReferenceSettings` of the
    comparison (solved at ``accuracy=high`` by default; ``reference=file path=<npz>`` reads one), the
    ``checkpoint`` (``best``, falling back to ``last``, or ``last``), ``output_dir`` (null:
    ``<RUN_DIR>/verify``), ``plot`` (the figure), ``gates`` (:class:`GateBounds`, or a mapping of them) and the
    ``runtime`` a solve of the reference runs on (:class:`~neural_ras.runtime.Runtime`, or a mapping)."""

    KEY: ClassVar[str] = ""

    accuracy: str = "high"
    checkpoint: str = "best"
    output_dir: str | None = None
    plot: bool = True
    gates: GateBounds = field(default_factory=GateBounds)
    runtime: Runtime = field(default_factory=Runtime)

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.reference == "none":
            raise ValueError("reference=none compares nothing: neural-ras-verify needs reference=solve or "
                             "reference=file path=<npz>")
        check_number("slices", self.slices, minimum=2, integer=True)
        check_checkpoint_name(self.checkpoint)
        check_flag("plot", self.plot)
        if self.output_dir is not None and not isinstance(self.output_dir, str):
            raise ValueError(f"output_dir must be a folder (a string) or null, got {self.output_dir!r}")
        if isinstance(self.gates, Mapping):
            object.__setattr__(self, "gates", section(GateBounds, "gates", self.gates))
        if not isinstance(self.gates, GateBounds):
            raise ValueError(f"gates must map gate names to bounds, got {self.gates!r}")
        if isinstance(self.runtime, Mapping):
            object.__setattr__(self, "runtime", section(Runtime, "runtime", self.runtime))

    def output_folder(self, run_dir: str | Path) -> Path:
        """Where the outputs go: ``output_dir``, else ``<run_dir>/verify``."""
        return Path(self.output_dir) if self.output_dir else Path(run_dir) / "verify"


REFERENCE_FREE = ("grid", "frame_dt", "offset")
"""Fingerprint fields a reference file may choose freely: its grid and frames, and the R-CLVF offset (the
reference is solved with the network's own)."""


def check_grid_file(path: str | Path, cfg: DictConfig) -> GridValueFunction:
    """Load a grid-values npz and check it is the run's value: kind, state dim, name and problem if recorded,
    and, when the file has a fingerprint, the inputs that define the function (:data:`REFERENCE_FREE` aside)."""
    path = Path(path)
    try:
        vf = GridValueFunction.load(path)
    except (FileNotFoundError, ValueError, OSError, KeyError) as err:  # the message names the file
        raise RunInputError(f"path: {err}") from err
    problem = Problem.from_config(cfg.problem)
    name = str(cfg.value)
    kind = problem.value_kind(name)
    problems = []
    if vf.kind != kind:
        problems.append(f"kind {vf.kind!r}, expected {kind!r}")
    if vf.grid.ndim != problem.dynamics.state_dim:
        problems.append(f"{vf.grid.ndim}-D grid, expected {problem.dynamics.state_dim}-D")
    if vf.meta.get("name") not in (None, name):
        problems.append(f"value {vf.meta['name']!r}, expected {name!r}")
    if vf.meta.get("problem") not in (None, problem.name):
        problems.append(f"problem {vf.meta['problem']!r}, expected {problem.name!r}")
    stored = vf.meta.get("fingerprint")
    if isinstance(stored, dict) and not problems:  # the same function: set, horizon, dynamics (any grid or solver)
        expected = {k: v for k, v in value_fingerprint(problem, name, None).items() if k not in REFERENCE_FREE}
        problems += fingerprint_differences(stored, expected)
    if problems:
        raise RunInputError(f"grid values {path} do not match the run's value {name!r}: " + "; ".join(problems))
    return vf


@dataclass
class RunVerification:
    """The outcome of :func:`verify_run`.

    Attributes:
        run_dir: the run folder; name: its value; problem: its problem.
        report: per-slice metrics (:class:`VerificationReport`).
        reference: the grid reference (nodes, value times ascending, values, level).
        neural: the network's values at the same nodes and times, ``(S, *grid.shape)``.
        source: where the reference came from (``solve`` on a shape, or a file).
        gates: gate name -> bound that was checked; failures: messages of the failed ones.
    """

    run_dir: Path
    name: str
    problem: Problem
    report: VerificationReport
    reference: GridReference
    neural: torch.Tensor
    source: dict[str, Any]
    kind: str
    meta: dict[str, Any]
    gates: dict[str, float] = field(default_factory=dict)
    failures: list[str] = field(default_factory=list)

    def to_json(self) -> dict[str, Any]:
        """Reference, grid, level, summary, slices, gates and their outcome as a JSON-ready dict."""
        report = self.report.to_json()
        return json_ready({
            "run_dir": str(self.run_dir),
            "problem": self.problem.name,
            "value": self.name,
            "kind": self.kind,
            "reference": self.source,
            "grid": {"lo": list(self.reference.grid.lo), "hi": list(self.reference.grid.hi),
                     "shape": list(self.reference.grid.shape)},
            "level": self.reference.level,
            "band": self.reference.band,
            "summary": report["summary"],
            "slices": report["slices"],
            **({"own_im": report["own_im"]} if "own_im" in report else {}),
            "gates": self.gates,
            "failures": self.failures,
            "passed": not self.failures,
        })


def check_gates(summary: dict[str, float], gates: GateBounds) -> tuple[dict[str, float], list[str]]:
    """The non-null gates and the messages of those ``summary`` (worst case over slices) fails."""
    used, failures = {}, []
    for gate, bound in dataclasses.asdict(gates).items():
        if bound is None:
            continue
        metric, side = GATES[gate]
        value = summary[metric]
        used[gate] = float(bound)
        bad = not math.isfinite(value) or (value > bound if side == "max" else value < bound)
        if bad:
            relation = "<=" if side == "max" else ">="
            failures.append(f"{gate}: {metric} = {value:.6g}, required {relation} {bound:g}")
    return used, failures


def verify_run(run_dir: str | Path, settings: VerifySettings | None = None) -> RunVerification:
    """Compare a trained run (a ``neural-ras-train`` run folder of one value) with its grid ground truth as
    ``settings`` say (see the module docstring; None: :class:`VerifySettings`' defaults). The output folder
    (:meth:`VerifySettings.output_folder`) is checked writable before the comparison starts; gate failures
    are listed in the result, not raised."""
    settings = VerifySettings() if settings is None else settings
    with settings.runtime.in_effect():
        return _verified(run_dir, settings)


def _verified(run_dir: str | Path, settings: VerifySettings) -> RunVerification:
    """:func:`verify_run` on its runtime's threads."""
    cfg, neural = load_run(run_dir, settings.checkpoint)
    check_creatable(settings.output_folder(run_dir), "output_dir")  # made only when the outputs are written
    name = str(cfg.value)
    if settings.reference == "file":
        path = reference_file(settings.path, name)
        check_grid_file(path, cfg)
        source: dict[str, Any] = {"file": str(path)}
    else:
        shape = list(settings.grid_shape) if settings.grid_shape else None
        source = {"solve": {"accuracy": settings.accuracy, "shape": shape}}
    reference, _ = build_reference(cfg.problem, name, value_settings_for(cfg, name), settings, settings.runtime)
    problem = Problem.from_config(cfg.problem)
    report = with_own_im(problem, neural, reference, compare_on_reference(neural, reference))
    grid = reference.grid
    states = grid.states(torch.float64).reshape(-1, grid.ndim)
    frames = torch.stack([torch.as_tensor(neural.value(states, float(t))).reshape(grid.shape) for t in reference.times])
    used, failures = check_gates(report.summary(), settings.gates)
    meta = {"source": "neural", "run_dir": str(Path(run_dir)), "checkpoint": settings.checkpoint, **neural.meta}
    return RunVerification(
        Path(run_dir), name, problem, report, reference, frames, source, neural.kind, meta,
        used, failures,
    )


def neural_grid_values(result: RunVerification) -> GridValueFunction:
    """The network's values at the reference nodes and times as a :class:`GridValueFunction`."""
    ref = result.reference
    times = torch.tensor(list(ref.times), dtype=torch.float64)
    meta = {**result.meta, "name": result.name, "problem": result.problem.name}
    return GridValueFunction(ref.grid, result.neural, times, result.kind, meta)


def write_outputs(result: RunVerification, output_dir: str | Path, plot: bool = True) -> dict[str, Path]:
    """``verification.json``, ``neural_values.npz`` (the ``neural-ras-grid`` npz layout) and, with
    ``plot``, ``figures/<value>.png``, each written through a temporary file; returns name -> path."""
    out = Path(output_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"report": out / "verification.json", "values": out / "neural_values.npz"}
    neural_grid_values(result).save(paths["values"])
    write_json_atomic(paths["report"], result.to_json())
    if plot:
        from neural_ras.plotting.figures import save_figure
        from neural_ras.plotting.verification import verification_figure

        paths["figure"] = out / "figures" / f"{result.name}.png"
        fig = verification_figure(result.reference, result.neural, f"{result.problem.name}: {result.name}")
        save_figure(fig, paths["figure"])
    return paths
