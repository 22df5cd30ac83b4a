"""What several workflows share: settings objects built from their config nodes, grid overrides, the size of
a tool's work (for the command line's choice of threads), and what the command line adds to a run's
outputs once its checks pass (:class:`RunOutputs`)."""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import hydra
from hydra.errors import InstantiationException
from omegaconf import DictConfig

from neural_ras.configs import to_plain
from neural_ras.io import atomic_path


@dataclass
class RunOutputs:
    """What a tool's run adds to its outputs once every check has passed and its output folder is held, so
    that a refused run writes nothing at all: ``files`` (paths relative to the run folder -> text: the
    command line's Hydra config, ``.hydra/{config,hydra,overrides}.yaml``) and ``on_start`` (called with the
    run folder: the command line's log file). :meth:`start` does both at most once."""

    files: Mapping[str, str] = field(default_factory=dict)
    on_start: Callable[[Path], None] | None = None
    started: bool = False

    def start(self, folder: Path, write_files: bool = True) -> None:
        """Call ``on_start`` and (``write_files``) write ``files`` into ``folder``, the first time only; a
        run that writes its files with its other outputs (:class:`~neural_ras.run_folder.RunUnit`) passes
        ``write_files=False``."""
        if self.started:
            return
        self.started = True
        if self.on_start is not None:
            self.on_start(folder)
        if write_files:
            self.write(folder)

    def write(self, folder: Path) -> None:
        """Write ``files`` into ``folder``, each through a temporary file."""
        for name, text in self.files.items():
            with atomic_path(Path(folder) / name) as tmp:
                tmp.write_text(text)


def instantiate_settings(node: DictConfig, key: str) -> Any:
    """The settings object of a ``_target_`` config node (``SolverSettings``, ``PropagationSettings``,
    ...), with a constructor's error re-raised as a ValueError that names the config key."""
    try:
        return hydra.utils.instantiate(node)
    except InstantiationException as err:
        cause = err.__cause__ if err.__cause__ is not None else err
        raise ValueError(f"{key}: {cause}") from err


def grid_overrides(cfg: Mapping[str, Any] | DictConfig | None, key: str) -> dict[str, Any]:
    """The non-null entries of a ``grid:`` (or ``candidates:``) override block (``lo``, ``hi``, ``shape``),
    each a list; ``key`` names the block in errors (``grid.shape must be a list ...``)."""
    out = {k: v for k, v in (to_plain(cfg) or {}).items() if v is not None}
    for name, value in out.items():
        if not isinstance(value, list):
            raise ValueError(f"{key}.{name} must be a list with one entry per state dimension, got {value!r}")
    return out


def work_size(cfg: DictConfig) -> int:
    """The nodes of the problem's grid (with ``cfg.grid``'s overrides), or its candidate states (with
    ``cfg.candidates``') where there are more: the size of one operation of a solve or a propagation."""
    from neural_ras.problem import Problem

    problem = Problem.from_config(cfg.problem, grid_overrides(cfg.get("grid"), "grid"))
    work = problem.grid.num_nodes
    if "candidates" in cfg:
        spec = {**grid_overrides(cfg.candidates, "candidates")}
        shape = spec.get("shape") or list(problem.candidate_grid().shape)
        work = max(work, int(math.prod(shape)))
    return work
