"""``neural-ras-verify``'s recipe: a trained run against its grid ground truth: load, compare slice by
slice, gate, write (:func:`verify_run`, :func:`write_outputs`).

:func:`verify_run` loads a ``neural-ras-train`` run folder (``config.yaml`` + a checkpoint, nothing
else), gets the grid value of the same name -- solved with :func:`neural_ras.ground_truth.solve_value`
on the run's problem (optionally on a coarser ``grid_shape``) or loaded from a ``neural-ras-grid``
npz -- and compares the network with it at the reference nodes, per value-time slice
(:mod:`neural_ras.metrics`: value MSE, max error where ``|V_grid - level| < band``, sign
agreement, IoU, false-safe and false-unsafe shares). Levels: 0 for reach and avoid sets; for the
R-CLVF (``level='auto'``) the grid's ``I_M`` level (largest level clear of the forever obstacle).

Signs: ``V <= level`` is the good set; *false safe* = the network claims good where the grid
says not (the dangerous error). Value time ``t <= 0``; slices ascend from ``-T`` to 0.

Bad input (missing, unreadable or mismatched config, checkpoint or grid file) raises
:class:`~neural_ras.neural.runs.RunInputError` naming the file and what was expected, before any long work.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig, open_dict

from neural_ras.grid.settings import ACCURACY_PRESETS
from neural_ras.grid.value_function import GridValueFunction
from neural_ras.ground_truth import fingerprint_differences, value_fingerprint
from neural_ras.io import check_writable, json_ready, write_json_atomic
from neural_ras.metrics import GridReference, VerificationReport, compare_on_reference
from neural_ras.neural.runs import RunInputError, load_run
from neural_ras.problem import Problem
from neural_ras.validation import check_number, check_numbers
from neural_ras.workflows.references import build_reference, value_settings_for, with_own_im

GATES: dict[str, tuple[str, str]] = {
    "max_false_safe": ("false_safe", "max"),
    "max_false_unsafe": ("false_unsafe", "max"),
    "min_iou": ("iou", "min"),
    "min_sign_agreement": ("sign_agreement", "min"),
    "max_error": ("max_error_band", "max"),
    "max_mse": ("mse", "max"),
}
"""Gate name -> (summary metric, whether the gate is an upper ``max`` or lower ``min`` bound)."""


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
        raise RunInputError(f"grid_values: {err}") from err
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


def check_gates(summary: dict[str, float], gates: dict[str, float | None]) -> tuple[dict[str, float], list[str]]:
    """The non-null gates and the messages of those ``summary`` (worst case over slices) fails."""
    unknown = sorted(set(gates) - set(GATES))
    if unknown:
        raise ValueError(f"unknown gates {unknown}; expected some of {sorted(GATES)}")
    used, failures = {}, []
    for gate, bound in gates.items():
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


def verify_run(
    run_dir: str | Path,
    *,
    grid_values: str | Path | None = None,
    grid_shape: list[int] | None = None,
    accuracy: str = "high",
    slices: int = 5,
    band: float = 0.1,
    level: str | float = "auto",
    which: str = "best",
    gates: dict[str, float | None] | None = None,
    output_dir: str | Path | None = None,
) -> RunVerification:
    """Compare a trained run with its grid ground truth (see the module docstring).

    Args:
        run_dir: a ``neural-ras-train`` run folder of one value.
        grid_values: a ``neural-ras-grid`` npz of the same value (else it is solved).
        grid_shape: solve on this grid instead of the run's problem grid (e.g. coarser, faster).
        accuracy: solver preset for the solve (``low`` .. ``very_high``).
        slices: value-time slices of a finite-horizon value (``>= 2``: ``-T`` .. 0).
        band: half-width of the band around the level for the max error.
        level: ``auto`` (0; the grid's I_M level for the R-CLVF) or a number.
        which: checkpoint, ``best`` (falls back to ``last``) or ``last``.
        gates: bounds on the summary (:data:`GATES`); failures are listed, not raised.
        output_dir: where :func:`write_outputs` will write; checked writable before the comparison starts.

    Every option is checked (a ValueError names it) before the run is loaded.
    """
    gates = dict(gates or {})
    for gate, bound in gates.items():
        check_number(f"gates.{gate}", bound, allow_none=True)
    check_gates({metric: 0.0 for metric, _ in GATES.values()}, gates)
    check_number("slices", slices, minimum=2, integer=True)
    check_number("band", band, minimum=0, strict_minimum=True)
    if level != "auto":
        check_number("level ('auto' or a number)", level)
    if accuracy not in ACCURACY_PRESETS:
        raise ValueError(f"accuracy must be one of {list(ACCURACY_PRESETS)}, got {accuracy!r}")
    if grid_shape is not None:
        grid_shape = list(check_numbers("grid_shape", grid_shape, minimum=2, integer=True))
    cfg, neural = load_run(run_dir, which)
    if output_dir is not None:
        check_writable(output_dir, "output_dir")
    name = str(cfg.value)
    if grid_values is not None:
        check_grid_file(grid_values, cfg)
        source: dict[str, Any] = {"file": str(grid_values)}
    else:
        source = {"solve": {"accuracy": accuracy, "shape": list(grid_shape) if grid_shape else None}}
    with open_dict(cfg):
        cfg.per_value = {}
        cfg.validation = {
            "reference": "solve" if grid_values is None else "file",
            "path": None if grid_values is None else str(grid_values),
            "grid_shape": list(grid_shape) if grid_shape else None,
            "accuracy": accuracy,
            "slices": int(slices),
            "band": float(band),
            "level": level,
        }
    reference, _ = build_reference(cfg, name, value_settings_for(cfg, name))
    problem = Problem.from_config(cfg.problem)
    report = with_own_im(problem, neural, reference, compare_on_reference(neural, reference))
    grid = reference.grid
    states = grid.states(torch.float64).reshape(-1, grid.ndim)
    frames = torch.stack([torch.as_tensor(neural.value(states, float(t))).reshape(grid.shape) for t in reference.times])
    used, failures = check_gates(report.summary(), gates)
    meta = {"source": "neural", "run_dir": str(Path(run_dir)), "checkpoint": which, **neural.meta}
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
