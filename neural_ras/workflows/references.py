"""The grid reference a network is validated against (training) and verified against
(``neural-ras-verify``): the grid value of the same name, solved or read from a file, sampled at
value-time slices, with the compared level and mask (:func:`build_reference`); and the coarse grid
value a network is warm-started from with ``init=coarse_grid`` (:func:`warm_start_value`); and an
R-CLVF network's own ``I_M`` compared with the grid's (:func:`with_own_im`).

Levels: 0 for reach and avoid sets; for the R-CLVF (``level='auto'``) the grid's ``I_M`` level (the
largest level clear of the forever obstacle; the median of the compared values without one). The
R-CLVF's error metrics leave out the nodes at or near its divergence cap.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig

from neural_ras.configs import section, to_plain
from neural_ras.domain import Grid
from neural_ras.grid.settings import SolverSettings
from neural_ras.grid.value_function import GridValueFunction
from neural_ras.ground_truth import solve_value
from neural_ras.metrics import (
    GridReference,
    OwnIM,
    VerificationReport,
    compare_values,
    reference_from_value_function,
    slice_times,
)
from neural_ras.neural.options import InitOptions, ValueSettings
from neural_ras.neural.reference_options import ReferenceSettings, ValidationSettings
from neural_ras.neural.residuals import make_chained_terminal, value_spec
from neural_ras.problem import Problem
from neural_ras.propagation import EmptyIMError, compute_im_level
from neural_ras.runtime import DEFAULT_RUNTIME, Runtime
from neural_ras.value import STATIONARY_KINDS, ValueFunction

VALUE_SETTINGS_KEYS = tuple(f.name for f in dataclasses.fields(ValueSettings))
VALUE_SET_NAMES = ("paper", "robust")
"""``neural-ras-train``'s value sets (several values, one run each)."""


def value_spec_kind(cfg: DictConfig, name: str) -> str:
    """The kind of value ``name`` of ``cfg.problem`` (``reach``, ``rclvf``, ...)."""
    return Problem.from_config(cfg.problem).value_kind(name)


def check_per_value(problem: Problem, per_value: Mapping[str, Any] | None) -> None:
    """Every key of ``per_value`` names a value of ``problem`` and every inner key a :class:`ValueSettings`
    field; a ValueError names both otherwise (``per_value.reach_9``, ``per_value.rclvf.colour``)."""
    names = problem.all_value_names()
    for value, overrides in (to_plain(per_value) or {}).items():
        if value not in names:
            raise ValueError(f"per_value.{value}: {value!r} is not a value of problem {problem.name!r}; expected "
                             f"one of {names}")
        _checked_overrides(value, overrides)


def _checked_overrides(value: str, overrides: Any) -> dict[str, Any]:
    """``per_value[value]`` as a dict of value settings (a ValueError names a key that is none)."""
    if not isinstance(overrides, Mapping):
        raise ValueError(f"per_value.{value} must map value_settings keys to values, got {overrides!r}")
    for key in overrides:
        if key not in VALUE_SETTINGS_KEYS:
            raise ValueError(f"per_value.{value}.{key}: {key!r} is not a value setting of {value}; expected some "
                             f"of {list(VALUE_SETTINGS_KEYS)}")
    return dict(overrides)


def value_settings_for(cfg: DictConfig, name: str) -> ValueSettings:
    """The :class:`ValueSettings` of value ``name``: ``value_settings`` with ``per_value[name]`` on top (a
    ValueError names the value). Training a value set (``value=paper``, ``value=robust``), the shared
    ``value_settings.horizon`` is the converged values' training horizon: a tube (whose horizon is the
    problem's) leaves it out."""
    per_value = to_plain(cfg.per_value) if "per_value" in cfg else {}
    overrides = _checked_overrides(name, (per_value or {})[name]) if name in (per_value or {}) else {}
    shared = dict(to_plain(cfg.value_settings))
    if str(cfg.get("value")) in VALUE_SET_NAMES and value_spec_kind(cfg, name) not in STATIONARY_KINDS:
        shared["horizon"] = None
    try:
        return section(ValueSettings, "value_settings", {**shared, **overrides})
    except ValueError as err:
        raise ValueError(f"value {name}: {err}") from err


def reference_file(path: str | Path, name: str) -> Path:
    """The grid file of value ``name`` at ``path``: the file itself, or ``<path>/<name>.npz`` for a folder."""
    path = Path(path)
    return path / f"{name}.npz" if path.is_dir() else path


def _solved(
    problem_cfg: Mapping[str, Any], name: str, offset: float | None, shape: Any, accuracy: str, runtime: Runtime
) -> GridValueFunction:
    """Value ``name`` solved on ``shape`` (None: the problem's grid) on ``runtime``; the R-CLVF with ``offset``
    when given, converged on every node below its cap (a network is compared with it there, not only where a
    RAS run reads it)."""
    overrides = {"shape": list(shape)} if shape else None
    if name == "rclvf" and offset is not None:
        problem_cfg = {**problem_cfg, "rclvf_offset": offset}
    problem = Problem.from_config(problem_cfg, overrides)
    settings = SolverSettings(accuracy=str(accuracy), rclvf_convergence="grid")
    return solve_value(problem, name, settings, runtime=runtime)


def warm_start_value(
    cfg: DictConfig, name: str, settings: ValueSettings, runtime: Runtime = DEFAULT_RUNTIME
) -> GridValueFunction | None:
    """The coarse grid value of ``init=coarse_grid`` (None otherwise): value ``name`` solved on
    ``init.grid_shape`` (default ``validation.grid_shape``) with ``init.accuracy``, with the run's R-CLVF
    offset."""
    init = section(InitOptions, "init", cfg.init)
    if init.warm_steps == 0:
        return None
    shape = init.grid_shape or section(ValidationSettings, "validation", cfg.validation).grid_shape
    return _solved(to_plain(cfg.problem), name, settings.rclvf_offset, shape, init.accuracy, runtime)


def _reference_value_function(
    reference: ReferenceSettings, problem_cfg: Mapping[str, Any], name: str, offset: float | None, runtime: Runtime
) -> GridValueFunction:
    """The grid reference of value ``name`` (``reference=file``: ``path``, a file or a folder holding
    ``<name>.npz``); for the R-CLVF with a given ``offset`` (``a``) it is solved with that offset, and a
    reference file must have been solved with it."""
    if reference.reference == "file":
        ref_vf = GridValueFunction.load(reference_file(reference.path, name), runtime=runtime)
        ref_offset = ref_vf.meta.get("a")
        if name == "rclvf" and offset is not None and ref_offset is not None and abs(ref_offset - offset) > 1e-9:
            raise ValueError(
                f"{reference.key('path')} {reference.path} is an R-CLVF with offset a = {ref_offset}, but the network "
                f"is trained with value_settings.rclvf_offset = {offset}; they must be the same function"
            )
        return ref_vf
    problem = Problem.from_config(problem_cfg)
    if problem.check_value_name(name).chained:
        source, path = reference.key("reference"), reference.key("path")
        raise ValueError(f"{source}=solve: {name} is chained to another value, which a solve here would need "
                         f"first; solve the chain with neural-ras-grid problem={problem.name} value_set=robust and "
                         f"give {source}=file {path}=<grid_dir>/{name}.npz (or {source}=none)")
    return _solved(problem_cfg, name, offset, reference.grid_shape, reference.accuracy, runtime)


def build_reference(
    problem_cfg: Mapping[str, Any],
    name: str,
    settings: ValueSettings,
    reference: ReferenceSettings,
    runtime: Runtime = DEFAULT_RUNTIME,
) -> tuple[GridReference | None, ValueSettings]:
    """The grid reference of value ``name`` of the problem ``problem_cfg``, trained with ``settings``, as
    ``reference`` says (None for ``reference=none``), and ``settings`` completed from it (the R-CLVF offset
    ``a`` when the problem leaves it open)."""
    if reference.reference == "none":
        return None, settings
    problem_cfg = to_plain(problem_cfg)
    ref_vf = _reference_value_function(reference, problem_cfg, name, settings.rclvf_offset, runtime)
    grid = ref_vf.grid
    problem = Problem.from_config(problem_cfg)
    if name == "rclvf" and settings.rclvf_offset is None and problem.rclvf_offset is None:
        settings = dataclasses.replace(settings, rclvf_offset=float(ref_vf.meta["a"]))
    chained = problem.check_value_name(name).chained
    spec = value_spec(
        problem, name, horizon=settings.horizon, rclvf_offset=settings.rclvf_offset,
        divergence_cap=settings.divergence_cap,
        chained=make_chained_terminal(problem, name, None, None) if chained else None,
    )
    times = slice_times(math.inf if spec.stationary else spec.horizon, reference.slices)
    frames = reference_from_value_function(ref_vf, grid, times, name=name)
    level = reference.level
    mask = None
    if spec.kind == "rclvf":
        ref_cap, net_cap = ref_vf.meta.get("divergence_cap"), spec.cap
        caps = [c for c in (ref_cap, net_cap) if c is not None]
        mask = frames.values[0] < 0.95 * min(caps) if caps else torch.isfinite(frames.values[0])
        if not bool(mask.any()):
            raise ValueError(
                f"the grid reference of {name} ({reference.source}, grid {list(grid.shape)}) is at or near the "
                f"divergence cap {min(caps) if caps else 'inf'} on every node (the smaller of the reference's "
                f"divergence_cap {ref_cap} and the network's value_settings.divergence_cap {net_cap}; D_gamma is "
                "empty below it), so no node can be compared and the check would pass vacuously; use a finer grid "
                "or a higher accuracy for the reference"
            )
        if level == "auto":
            level = _rclvf_level(problem, grid, ref_vf, frames.values[0][mask], name, reference)
    level = 0.0 if level == "auto" else float(level)
    return GridReference(name, grid, times, frames.values, level, float(reference.band), mask), settings


def _rclvf_level(
    problem: Problem, grid: Grid, ref_vf: GridValueFunction, compared: torch.Tensor, name: str,
    reference: ReferenceSettings,
) -> float:
    """The R-CLVF's ``level='auto'``: the grid's ``I_M`` level with a forever obstacle, else the median
    of the compared values; a ValueError says why when it is undefined (an empty comparison)."""
    try:
        if problem.forever_obstacle is not None:
            return float(compute_im_level(dataclasses.replace(problem, grid=grid), ref_vf))
        return float(compared.median())
    except ValueError as err:
        raise ValueError(
            f"the I_M level of the grid reference of {name} ({reference.source}) is undefined, so the comparison "
            f"would be empty: {err}; use a finer grid or a higher accuracy for the reference, or give "
            f"{reference.key('level')}=<number>"
        ) from err


def with_own_im(
    problem: Problem, value_function: ValueFunction, reference: GridReference, report: VerificationReport
) -> VerificationReport:
    """``report`` with the R-CLVF's own ``I_M`` (:class:`~neural_ras.metrics.OwnIM`) when ``value_function``
    is an R-CLVF and ``problem`` has a forever obstacle (else ``report`` unchanged).

    The own level is :func:`compute_im_level` of ``value_function`` on the reference's grid (as the
    reference's own level is), and its set ``{V <= own level}`` is compared with ``{V_grid <= reference.level}``
    at the converged slice, so the metrics say how well the network's ``I_M`` stands in for the grid's.
    """
    if value_function.kind != "rclvf" or problem.forever_obstacle is None:
        return report
    try:
        level = float(compute_im_level(dataclasses.replace(problem, grid=reference.grid), value_function))
    except EmptyIMError as err:
        return dataclasses.replace(report, own_im=OwnIM(None, reason=str(err)))
    grid = reference.grid
    states = grid.states(torch.float64).reshape(-1, grid.ndim)
    t = float(reference.times[-1])
    values = torch.as_tensor(value_function.value(states, t)).reshape(grid.shape)
    metrics = compare_values(values, reference.values[-1], t, reference.level, reference.band, reference.mask, level)
    return dataclasses.replace(report, own_im=OwnIM(level, metrics))
