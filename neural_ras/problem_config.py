"""The parts of a problem config (``conf/problem/*.yaml``): its keys, sets, dynamics, grids and named
states, each parsed with errors that name the config key they concern
(:meth:`neural_ras.problem.Problem.from_config`)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from neural_ras.domain import Grid
from neural_ras.dynamics import ControlAffineDynamics, make_dynamics
from neural_ras.sets import ImplicitSet, make_set
from neural_ras.validation import check_numbers


@dataclass(frozen=True)
class NamedState:
    """An initial state named in the problem, with the outcome the paper reports (if any)."""

    name: str
    state: tuple[float, ...]
    expected: str | None = None


REQUIRED_KEYS = ("name", "dynamics", "targets", "reach_times", "poi", "gamma", "hat_gamma", "grid")
OPTIONAL_KEYS = ("obstacles", "avoid_times", "forever_obstacle", "norm_dims", "rclvf_offset", "frame_dt",
                 "finish_horizon", "finish_frame_dt", "candidates", "named_states", "description")


def config_mapping(label: str, value: Any) -> Mapping[str, Any]:
    """``value`` if it is a mapping, else a ValueError naming the config key ``label``."""
    if not isinstance(value, Mapping):
        raise ValueError(f"{label} must be a mapping, got {value!r}")
    return value


def named_states_from_config(cfg: Any) -> tuple[NamedState, ...]:
    """The ``problem.named_states`` mapping ``{name: {state: [...], expected: ...}}``."""
    out = []
    for name, spec in config_mapping("problem.named_states", cfg).items():
        label = f"problem.named_states.{name}"
        state = check_numbers(f"{label}.state", config_mapping(label, spec).get("state"))
        out.append(NamedState(str(name), tuple(float(x) for x in state), spec.get("expected")))
    return tuple(out)


def sets_from_config(label: str, specs: Any) -> tuple[ImplicitSet, ...]:
    """The sets of a config list (``problem.targets``, ``problem.obstacles``); errors name the entry."""
    if not isinstance(specs, Sequence) or isinstance(specs, str):
        raise ValueError(f"{label} must be a list of set specs, got {specs!r}")
    out = []
    for i, spec in enumerate(specs):
        try:
            out.append(make_set(spec))
        except ValueError as err:
            raise ValueError(f"{label}.{i}: {err}") from err
    return tuple(out)


def dynamics_from_config(cfg: Any) -> tuple[dict[str, Any], ControlAffineDynamics]:
    """``({"system": name, "params": {...}}, dynamics)`` of a ``problem.dynamics`` node."""
    dyn_cfg = dict(config_mapping("problem.dynamics", cfg))
    if "system" not in dyn_cfg:
        raise ValueError(f"problem dynamics {dyn_cfg} lacks 'system'")
    params = dyn_cfg.pop("params", {}) or {}
    system = {"system": dyn_cfg.pop("system"), "params": dict(config_mapping("problem.dynamics.params", params))}
    if dyn_cfg:
        raise ValueError(f"problem dynamics has unknown keys {sorted(dyn_cfg)}; expected system, params")
    return system, make_dynamics(system["system"], **system["params"])


def grid_from_config(cfg: Mapping[str, Any], dynamics: ControlAffineDynamics, label: str) -> Grid:
    """A grid node (``lo``, ``hi``, ``shape``, optional ``periodic_dims``: the dynamics' by default)."""
    unknown = sorted(set(cfg) - {"lo", "hi", "shape", "periodic_dims"})
    missing = sorted({"lo", "hi", "shape"} - set(cfg))
    if unknown or missing:
        raise ValueError(f"{label} needs lo, hi and shape (and optional periodic_dims); "
                         f"missing {missing}, unknown {unknown}")
    return Grid.from_config(**{"periodic_dims": list(dynamics.periodic_dims), **cfg}, label=label)
