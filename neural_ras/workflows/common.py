"""What several workflows share: settings objects built from their config nodes, grid overrides, the size of
a tool's work (for the command line's choice of threads)."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import hydra
from hydra.errors import InstantiationException
from omegaconf import DictConfig

from neural_ras.configs import to_plain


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
