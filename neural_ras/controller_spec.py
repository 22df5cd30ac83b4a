"""What rebuilds the controller of a ``neural-ras-ras`` run: ``controller.json`` beside its ``ras.npz``.

A RAS set is only as good as the controller that comes with it: :class:`ControllerSpec` records
everything :class:`~neural_ras.controller.ACSController` needs to act exactly as the certified run did
-- the problem (its config and grid), the mode, where the values came from (a grid folder, or
training runs with the grid folder that certified them), the propagation settings the run used
(band, margins, sampling, seeds, draws), the stabilize rate of neural runs and the ``I_M`` level --
and the run's ``ras.npz`` holds each accepted state's certified control draw and its random-stream
key. :meth:`ControllerSpec.build` loads the values (nothing is solved: a missing file is an error).

The files are one run's (:mod:`neural_ras.run_folder`): :func:`load_run_files` checks them against the
run's ``manifest.json`` (each file's SHA-256 digest and the run's identity), every field of
``controller.json`` (:meth:`ControllerSpec.from_json`: finite ``im_level``, settings that parse with every
key), ``ras.npz`` against itself (each ``reason`` agrees with ``accepted``, each accepted state has a
draw) and both against ``report.json`` (counts, reasons, mode, level, settings), and refuses with one line
naming the file and the field.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

from neural_ras.grid.storage import ValueStorage
from neural_ras.grid.value_function import GridValueFunction
from neural_ras.ground_truth import load_grid_values
from neural_ras.io import json_ready, write_json_atomic
from neural_ras.neural.runs import load_neural_values
from neural_ras.problem import Problem
from neural_ras.propagation import PropagationSettings, Reason
from neural_ras.propagation.modes import MODES, resolve_mode
from neural_ras.run_folder import read_manifest
from neural_ras.value import ValueFunction

SPEC_FILE = "controller.json"
RAS_FILE = "ras.npz"
REPORT_FILE = "report.json"
RUN_FILES = (SPEC_FILE, RAS_FILE, REPORT_FILE)
"""The files a controller is rebuilt from, each checked against the run's manifest."""
FORMAT = 2
SOURCES = ("grid", "neural")
CHECKPOINTS = ("best", "last")
RAS_ARRAYS = ("states", "accepted", "reason", "reason_names", "removal_time", "draw", "draw_key", "run_id")
RERUN = "run neural-ras-ras again into that folder"


def _bad(path: Path, key: str, what: str) -> ValueError:
    return ValueError(f"{path}: {key} {what}; {RERUN}")


def _finite(path: Path, key: str, value: Any, positive: bool = False) -> float:
    """``value`` as a float when it is a finite number (> 0 with ``positive``), else a ValueError naming it."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise _bad(path, key, f"must be a finite number, got {value!r}")
    if positive and not value > 0:
        raise _bad(path, key, f"must be > 0, got {value!r}")
    return float(value)


@dataclass(frozen=True)
class ControllerSpec:
    """How to rebuild a run's controller (see the module docstring).

    Attributes:
        problem: the problem config (``conf/problem/*.yaml`` shape) and ``grid``, the grid it ran on.
        mode: ``robust`` or ``paper`` (resolved).
        source: ``grid`` or ``neural``.
        grid_dir: the grid values' folder (the ground truth of a neural run).
        settings: the propagation settings of the run (``PropagationSettings.to_json``).
        im_level: the ``I_M`` level the run finished states at.
        hat_gamma: the stabilize rate the run's ACSs used (a neural run's ``neural_stabilize_rate`` times
            the problem's); None: the problem's.
        runs, checkpoint: a neural run's training runs and checkpoint choice.
        storage: how the run kept its grid values (``ValueStorage.to_json``): the controller keeps them so, so
            that it acts on the very numbers the run certified with.
        run_id: the identity of the run that wrote it (its manifest's).
    """

    problem: Mapping[str, Any]
    grid: Mapping[str, Any]
    mode: str
    source: str
    grid_dir: str
    settings: Mapping[str, Any]
    im_level: float
    hat_gamma: float | None = None
    runs: str | None = None
    checkpoint: str = "best"
    storage: Mapping[str, Any] = field(default_factory=lambda: ValueStorage().to_json())
    extra: Mapping[str, Any] = field(default_factory=dict)
    run_id: str | None = None

    def __post_init__(self) -> None:
        if self.source not in SOURCES:
            raise ValueError(f"controller source must be one of {list(SOURCES)}, got {self.source!r}")
        if self.source == "neural" and not self.runs:
            raise ValueError("a neural controller needs the training runs folder (runs)")

    def to_json(self) -> dict[str, Any]:
        """What ``controller.json`` holds."""
        return {"format": FORMAT, **json_ready(dataclasses.asdict(self))}

    def save(self, output_dir: str | Path) -> Path:
        """Write ``<output_dir>/controller.json`` atomically."""
        path = Path(output_dir) / SPEC_FILE
        write_json_atomic(path, self.to_json())
        return path

    @classmethod
    def from_json(cls, data: Any, path: Path) -> ControllerSpec:
        """The spec ``controller.json`` at ``path`` holds, every field checked (a ValueError naming it)."""
        if not isinstance(data, dict) or data.get("format") != FORMAT:
            raise ValueError(f"{path} is not a controller spec of format {FORMAT}")
        data = {k: v for k, v in data.items() if k != "format"}
        names = [f.name for f in dataclasses.fields(cls)]
        for key in names:
            if key not in data:
                raise _bad(path, key, "is missing")
        unknown = sorted(set(data) - set(names))
        if unknown:
            raise _bad(path, unknown[0], "is not a field of a controller spec")
        for key in ("problem", "grid", "settings", "storage", "extra"):
            if not isinstance(data[key], Mapping):
                raise _bad(path, key, f"must be a mapping, got {data[key]!r}")
        if data["mode"] not in MODES:
            raise _bad(path, "mode", f"must be one of {list(MODES)}, got {data['mode']!r}")
        if data["source"] not in SOURCES:
            raise _bad(path, "source", f"must be one of {list(SOURCES)}, got {data['source']!r}")
        for key, allow_none in (("grid_dir", False), ("runs", True), ("run_id", False)):
            value = data[key]
            if not ((value is None and allow_none) or (isinstance(value, str) and value)):
                raise _bad(path, key, f"must be a non-empty string{' or null' if allow_none else ''}, got {value!r}")
        if data["checkpoint"] not in CHECKPOINTS:
            raise _bad(path, "checkpoint", f"must be one of {list(CHECKPOINTS)}, got {data['checkpoint']!r}")
        data["im_level"] = _finite(path, "im_level", data["im_level"])
        if data["hat_gamma"] is not None:
            data["hat_gamma"] = _finite(path, "hat_gamma", data["hat_gamma"], positive=True)
        try:
            settings = PropagationSettings.from_json(data["settings"], strict=True)
        except (TypeError, ValueError) as err:
            raise _bad(path, "settings", f"do not parse: {err}") from err
        try:
            ValueStorage(**data["storage"])
        except (TypeError, ValueError) as err:
            raise _bad(path, "storage", f"does not parse: {err}") from err
        if settings.mode != data["mode"]:
            raise _bad(path, "settings.mode", f"is {settings.mode!r}, the spec's mode {data['mode']!r}")
        try:
            return cls(**data)
        except (TypeError, ValueError) as err:
            raise ValueError(f"{path} does not hold a controller spec: {err}") from err

    @classmethod
    def load(cls, output_dir: str | Path) -> ControllerSpec:
        """Read ``<output_dir>/controller.json`` (a ValueError naming the file, and the field, when it is missing
        or not one; :meth:`from_json`). Its run's other files are checked by :func:`load_run_files`."""
        path = Path(output_dir) / SPEC_FILE
        if not path.is_file():
            raise ValueError(f"{path} is missing: expected the controller.json that neural-ras-ras writes")
        try:
            data = json.loads(path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as err:
            raise ValueError(f"{path} is not JSON: {err}") from err
        return cls.from_json(data, path)

    def build(self, names: Sequence[str] | None = None
              ) -> tuple[Problem, dict[str, ValueFunction], PropagationSettings, dict[str, GridValueFunction]]:
        """``(problem, values, settings, grid_values)``: the run's problem (its ACS rate applied), the
        values its ACSs used (``names`` of them; None: all its mode reads), its settings and the grid values
        (the held-step margins of neural values)."""
        problem = Problem.from_config(self.problem, self.grid)
        if self.hat_gamma is not None:
            problem = dataclasses.replace(problem, hat_gamma=float(self.hat_gamma))
        names = list(names) if names is not None else resolve_mode(self.mode, problem).value_names()
        grid_values = load_grid_values(problem, self.grid_dir, names, storage=ValueStorage(**self.storage))
        settings = PropagationSettings.from_json({**self.settings, "mode": self.mode}, strict=True)
        if self.source == "grid":
            return problem, dict(grid_values), settings, grid_values
        neural = load_neural_values(problem, self.runs, self.checkpoint, names=names)
        return problem, dict(neural), settings, grid_values


def _ras_arrays(path: Path, run_id: str) -> dict[str, np.ndarray]:
    """``ras.npz``'s arrays, each checked (shapes, dtypes, reason codes) and against each other: a state is
    accepted exactly when its reason is ``ACCEPTED``, and has a certified draw (``>= 0``) exactly then."""
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {key: data[key] for key in data.files}
    except Exception as err:  # any bytes np.load cannot read are a bad file
        raise ValueError(f"{path} is not a readable npz ({type(err).__name__}: {err}); {RERUN}") from err
    missing = [k for k in RAS_ARRAYS if k not in arrays]
    if missing:
        raise _bad(path, missing[0], "is missing (written by an older neural-ras-ras?)")
    if str(arrays["run_id"]) != run_id:
        raise _bad(path, "run_id", f"is {str(arrays['run_id'])!r}, not the manifest's {run_id!r}")
    states = arrays["states"]
    if states.ndim != 2 or states.dtype.kind != "f" or not np.isfinite(states).all():
        raise _bad(path, "states", f"must be finite (N, n) floats, got {states.dtype} {states.shape}")
    count = states.shape[0]
    kinds = {"accepted": "b", "reason": "iu", "removal_time": "f", "draw": "iu", "draw_key": "iu"}
    for key, kind in kinds.items():
        if arrays[key].shape != (count,) or arrays[key].dtype.kind not in kind:
            raise _bad(path, key, f"must be ({count},) of kind {kind!r}, got {arrays[key].dtype} {arrays[key].shape}")
    if [str(name) for name in arrays["reason_names"].tolist()] != [r.name for r in Reason]:
        raise _bad(path, "reason_names", f"are not {[r.name for r in Reason]}")
    reason, accepted = arrays["reason"], arrays["accepted"]
    if ((reason < 0) | (reason >= len(Reason))).any():
        raise _bad(path, "reason", f"holds codes outside 0 .. {len(Reason) - 1}")
    disagree = np.flatnonzero(accepted != (reason == int(Reason.ACCEPTED)))
    if disagree.size:
        row = int(disagree[0])
        raise _bad(path, "accepted", f"contradicts reason at {disagree.size} states (e.g. row {row}: accepted "
                   f"{bool(accepted[row])}, reason {Reason(int(reason[row])).name})")
    if (accepted != (arrays["draw"] >= 0)).any():
        raise _bad(path, "draw", "must be >= 0 exactly at the accepted states")
    return arrays


def _check_report(path: Path, spec: ControllerSpec, arrays: Mapping[str, np.ndarray]) -> None:
    """``report.json`` against the spec and the arrays: run, mode, counts, reasons, ``I_M`` level, settings and
    storage."""
    try:
        report = json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise ValueError(f"{path} is not JSON ({err}); {RERUN}") from err
    if not isinstance(report, dict):
        raise _bad(path, "the report", "is not a mapping")
    counts = np.bincount(arrays["reason"].astype(np.int64), minlength=len(Reason))
    expected = {"run_id": spec.run_id, "mode": spec.mode, "candidates": int(arrays["accepted"].size),
                "accepted": int(arrays["accepted"].sum()), "im_level": spec.im_level,
                "reasons": {r.name: int(counts[r]) for r in Reason}, "settings": json_ready(dict(spec.settings)),
                "storage": json_ready(dict(spec.storage))}
    for key, want in expected.items():
        if report.get(key) != want:
            raise _bad(path, key, f"is {report.get(key)!r}, where {SPEC_FILE} and {RAS_FILE} give {want!r}")


@dataclass(frozen=True)
class RunFiles:
    """A run's checked files: its controller spec and ``ras.npz``'s arrays."""

    spec: ControllerSpec
    arrays: Mapping[str, np.ndarray]


def load_run_files(output_dir: str | Path) -> RunFiles:
    """A ``neural-ras-ras`` run's files, checked (module docstring): a ValueError naming the file and field."""
    folder = Path(output_dir)
    manifest = read_manifest(folder, RUN_FILES, RERUN)
    spec = ControllerSpec.load(folder)
    if spec.run_id != manifest.run_id:
        raise _bad(folder / SPEC_FILE, "run_id", f"is {spec.run_id!r}, not the manifest's {manifest.run_id!r}")
    arrays = _ras_arrays(folder / RAS_FILE, manifest.run_id)
    if arrays["states"].shape[1] != len(spec.grid.get("shape", ())):
        raise _bad(folder / RAS_FILE, "states", f"have {arrays['states'].shape[1]} dimensions, the grid "
                   f"{len(spec.grid.get('shape', ()))}")
    _check_report(folder / REPORT_FILE, spec, arrays)
    return RunFiles(spec, arrays)


def accepted_draws(arrays: Mapping[str, np.ndarray]) -> tuple[Tensor, Tensor]:
    """``(states (A, n), keys (A,))`` of checked ``ras.npz`` arrays (:func:`load_run_files`)."""
    accepted = torch.from_numpy(arrays["accepted"]).bool()
    return torch.from_numpy(arrays["states"])[accepted], torch.from_numpy(arrays["draw_key"].astype(np.int64))[accepted]


def certified_draws(output_dir: str | Path) -> tuple[Tensor, Tensor]:
    """``(states (A, n), keys (A,))``: the accepted initial states of a run and the random-stream key of
    each one's certified control draw, from ``<output_dir>/ras.npz`` (every file of the run checked first,
    :func:`load_run_files`)."""
    return accepted_draws(load_run_files(output_dir).arrays)
