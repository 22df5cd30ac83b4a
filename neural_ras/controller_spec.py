"""What rebuilds the controller of a ``neural-ras-ras`` run: ``controller.json`` beside its ``ras.npz``.

A RAS set is only as good as the controller that comes with it: :class:`ControllerSpec` records
everything :class:`~neural_ras.controller.ACSController` needs to act exactly as the certified run did
-- the problem (its config and grid), the mode, where the values came from (a grid folder, or
training runs with the grid folder that certified them), the propagation settings the run used
(band, margins, sampling, seeds, draws), the stabilize rate of neural runs and the ``I_M`` level --
and the run's ``ras.npz`` holds each accepted state's certified control draw and its random-stream
key. :meth:`ControllerSpec.build` loads the values (nothing is solved: a missing file is an error).
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

from neural_ras.grid.value_function import GridValueFunction
from neural_ras.ground_truth import load_grid_values
from neural_ras.io import json_ready, write_json_atomic
from neural_ras.neural.runs import load_neural_values
from neural_ras.problem import Problem
from neural_ras.propagation import PropagationSettings
from neural_ras.propagation.modes import resolve_mode
from neural_ras.value import ValueFunction

SPEC_FILE = "controller.json"
FORMAT = 1
SOURCES = ("grid", "neural")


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
    extra: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.source not in SOURCES:
            raise ValueError(f"controller source must be one of {list(SOURCES)}, got {self.source!r}")
        if self.source == "neural" and not self.runs:
            raise ValueError("a neural controller needs the training runs folder (runs)")

    def save(self, output_dir: str | Path) -> Path:
        """Write ``<output_dir>/controller.json`` atomically."""
        path = Path(output_dir) / SPEC_FILE
        write_json_atomic(path, {"format": FORMAT, **json_ready(dataclasses.asdict(self))})
        return path

    @classmethod
    def load(cls, output_dir: str | Path) -> ControllerSpec:
        """Read ``<output_dir>/controller.json`` (a ValueError naming the file when it is missing or not one)."""
        path = Path(output_dir) / SPEC_FILE
        if not path.is_file():
            raise ValueError(f"{path} is missing: expected the controller.json that neural-ras-ras writes")
        try:
            data = json.loads(path.read_text())
        except json.JSONDecodeError as err:
            raise ValueError(f"{path} is not JSON: {err}") from err
        if not isinstance(data, dict) or data.pop("format", None) != FORMAT:
            raise ValueError(f"{path} is not a controller spec of format {FORMAT}")
        try:
            return cls(**data)
        except TypeError as err:
            raise ValueError(f"{path} does not hold a controller spec: {err}") from err

    def build(self) -> tuple[Problem, dict[str, ValueFunction], PropagationSettings, dict[str, GridValueFunction]]:
        """``(problem, values, settings, grid_values)``: the run's problem (its ACS rate applied), the
        values its ACSs used, its settings and the grid values (the held-step margins of neural values)."""
        problem = Problem.from_config(self.problem, self.grid)
        if self.hat_gamma is not None:
            problem = dataclasses.replace(problem, hat_gamma=float(self.hat_gamma))
        names = resolve_mode(self.mode, problem).value_names()
        grid_values = load_grid_values(problem, self.grid_dir, names)
        settings = PropagationSettings.from_json({**self.settings, "mode": self.mode})
        if self.source == "grid":
            return problem, dict(grid_values), settings, grid_values
        neural = load_neural_values(problem, self.runs, self.checkpoint, names=names)
        return problem, dict(neural), settings, grid_values


def certified_draws(output_dir: str | Path) -> tuple[Tensor, Tensor]:
    """``(states (A, n), keys (A,))``: the accepted initial states of a run and the random-stream key of
    each one's certified control draw, from ``<output_dir>/ras.npz``."""
    path = Path(output_dir) / "ras.npz"
    if not path.is_file():
        raise ValueError(f"{path} is missing: expected the ras.npz that neural-ras-ras writes")
    with np.load(path, allow_pickle=False) as data:
        missing = [k for k in ("states", "accepted", "draw_key") if k not in data.files]
        if missing:
            raise ValueError(f"{path} lacks {missing}: written by an older neural-ras-ras; run it again")
        accepted = torch.from_numpy(data["accepted"]).bool()
        return torch.from_numpy(data["states"])[accepted], torch.from_numpy(data["draw_key"])[accepted]
