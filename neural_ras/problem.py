"""The reach-avoid-stabilize problem specification, validated on construction.

Time series are in *forward* time ``s`` with ``t_{r,0} = t_{a,0} = 0`` (the paper's ``t``, shifted to
0): target ``i`` (1-based, as in the paper) must be reached within ``[t_{r,i-1}, t_{r,i}]`` and
obstacle ``j`` avoided on ``[t_{a,j-1}, t_{a,j}]``; ``forever_obstacle`` is avoided for all time.
The R-CLVF uses ``h(x) = ||x[norm_dims] - poi[norm_dims]|| - a``.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from torch import Tensor

from neural_ras.configs import config_dir, to_plain
from neural_ras.domain import Grid
from neural_ras.dynamics import ControlAffineDynamics
from neural_ras.problem_config import (
    OPTIONAL_KEYS,
    REQUIRED_KEYS,
    NamedState,
    config_mapping,
    dynamics_from_config,
    grid_from_config,
    named_states_from_config,
    sets_from_config,
)
from neural_ras.sets import ImplicitSet, make_set
from neural_ras.validation import check_file_name, check_finite_tree, check_number, check_numbers
from neural_ras.value import ValueName

EDGE_CELLS = 2.0
"""Width, in cells, of the strip along the grid's non-periodic faces that robust values avoid
(:meth:`Problem.robust_obstacle_function`)."""


def _time_series(values: Sequence[float], count: int, name: str, what: str) -> tuple[float, ...]:
    """Validate a time series of ``count`` windows: ``count + 1`` strictly increasing entries from 0."""
    series = tuple(float(v) for v in check_numbers(f"problem.{name}", values))
    if len(series) != count + 1:
        raise ValueError(
            f"{name} {list(series)} has {len(series)} entries; {count} {what} need {count + 1} "
            f"(t_0 = 0 then one deadline each)"
        )
    if series[0] != 0.0:
        raise ValueError(f"{name} {list(series)} must start at 0 (the initial time), got {series[0]}")
    steps = [b - a for a, b in itertools.pairwise(series)]
    if any(not math.isfinite(v) for v in series) or any(s <= 0 for s in steps):
        raise ValueError(f"{name} {list(series)} must be finite and strictly increasing")
    return series


CHECK_NODES = 1 << 20
"""Nodes a set is first checked on (evenly strided) before the whole grid is scanned in chunks."""


@dataclass(frozen=True)
class Problem:
    """A RAS problem. Build it with :meth:`from_config` (YAML) or directly; everything is checked.

    Attributes:
        name: identifier used in file names and reports.
        dynamics: the shared torch dynamics.
        targets: ``q1 >= 1`` target sets (``r_i = phi_i <= 0`` inside).
        reach_times: ``q1 + 1`` forward times ``[0, t_{r,1}, ..., t_{r,q1}]``.
        obstacles: ``q2 >= 0`` windowed obstacles (``c_j = -phi_j >= 0`` inside).
        avoid_times: ``q2 + 1`` forward times ``[0, t_{a,1}, ...]`` (just ``[0]`` when ``q2 = 0``).
        forever_obstacle: the obstacle avoided for all time, or None.
        poi: the point of interest, ``n`` entries.
        norm_dims: dims of the norm in ``h``.
        gamma: R-CLVF decay rate, ``> 0``.
        hat_gamma: rate used in the stabilize ACS, ``0 <= hat_gamma < gamma``.
        grid: the computational domain and resolution.
        rclvf_offset: the constant ``a`` of ``h``; None computes it (``min`` of the gamma = 0 value).
        frame_dt: spacing of stored value frames in seconds.
        finish_horizon: robust mode: the seconds after the last deadline within which a state must
            enter ``I_M`` (the window of the ``finish`` value).
        finish_frame_dt: spacing of the ``finish`` value's frames; None: ``finish_horizon / 50``.
        candidates: grid of candidate initial states for Algorithm 1 (default: ``grid``).
        named_states: initial states whose trajectories are reported.
        system: registry name of the dynamics and its parameters (for reports and reloading).
    """

    name: str
    dynamics: ControlAffineDynamics
    targets: tuple[ImplicitSet, ...]
    reach_times: tuple[float, ...]
    obstacles: tuple[ImplicitSet, ...]
    avoid_times: tuple[float, ...]
    forever_obstacle: ImplicitSet | None
    poi: tuple[float, ...]
    norm_dims: tuple[int, ...]
    gamma: float
    hat_gamma: float
    grid: Grid
    rclvf_offset: float | None = None
    frame_dt: float = 0.01
    finish_horizon: float = 5.0
    finish_frame_dt: float | None = None
    candidates: Grid | None = None
    named_states: tuple[NamedState, ...] = ()
    system: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = self.dynamics.state_dim
        check_file_name("problem.name", self.name)
        object.__setattr__(self, "targets", tuple(self.targets))
        object.__setattr__(self, "obstacles", tuple(self.obstacles))
        object.__setattr__(
            self, "reach_times", _time_series(self.reach_times, len(self.targets), "reach_times", "targets")
        )
        object.__setattr__(
            self, "avoid_times", _time_series(self.avoid_times, len(self.obstacles), "avoid_times", "obstacles")
        )
        if not self.targets:
            raise ValueError("a RAS problem needs at least one target (targets is empty)")
        if self.grid.ndim != n:
            raise ValueError(f"grid has {self.grid.ndim} dimensions, the {self.system.get('system', 'system')} has {n}")
        if tuple(self.grid.periodic_dims) != tuple(self.dynamics.periodic_dims):
            raise ValueError(
                f"grid periodic_dims {list(self.grid.periodic_dims)} differ from the dynamics' "
                f"{list(self.dynamics.periodic_dims)}"
            )
        if self.candidates is not None and (
            self.candidates.ndim != n
            or any(
                a < b or c > d for a, b, c, d in zip(self.candidates.lo, self.grid.lo, self.candidates.hi, self.grid.hi)
            )
        ):
            raise ValueError(
                f"candidate grid [{list(self.candidates.lo)}, {list(self.candidates.hi)}] must lie inside the grid "
                f"[{list(self.grid.lo)}, {list(self.grid.hi)}] with {n} dimensions"
            )
        object.__setattr__(self, "poi", tuple(float(v) for v in check_numbers("problem.poi", self.poi)))
        if len(self.poi) != n:
            raise ValueError(f"poi {list(self.poi)} has {len(self.poi)} entries, expected {n}")
        if not self._inside_domain(self.poi):
            raise ValueError(f"poi {list(self.poi)} lies outside the grid [{list(self.grid.lo)}, {list(self.grid.hi)}]")
        object.__setattr__(self, "norm_dims", check_numbers("problem.norm_dims", self.norm_dims, integer=True))
        if not self.norm_dims or any(not 0 <= d < n for d in self.norm_dims):
            raise ValueError(f"norm_dims {list(self.norm_dims)} must be a non-empty subset of 0..{n - 1}")
        gamma = check_number("problem.gamma", self.gamma, minimum=0, strict_minimum=True)
        object.__setattr__(self, "gamma", float(gamma))
        object.__setattr__(self, "hat_gamma", float(check_number("problem.hat_gamma", self.hat_gamma, minimum=0)))
        if not self.hat_gamma < self.gamma:
            raise ValueError(
                f"problem.hat_gamma must satisfy 0 <= hat_gamma < gamma = {self.gamma}, got {self.hat_gamma}"
            )
        if check_number("problem.rclvf_offset", self.rclvf_offset, minimum=0, allow_none=True) is not None:
            object.__setattr__(self, "rclvf_offset", float(self.rclvf_offset))
        object.__setattr__(self, "frame_dt", float(check_number("problem.frame_dt", self.frame_dt, minimum=0,
                                                                strict_minimum=True)))
        check_number("problem.finish_horizon", self.finish_horizon, minimum=0, strict_minimum=True)
        check_number("problem.finish_frame_dt", self.finish_frame_dt, minimum=0, strict_minimum=True, allow_none=True)
        object.__setattr__(self, "finish_horizon", float(self.finish_horizon))
        if self.finish_frame_dt is not None:
            object.__setattr__(self, "finish_frame_dt", float(self.finish_frame_dt))
        for label, sets in (("target", self.targets), ("obstacle", self.obstacles)):
            for i, s in enumerate(sets, start=1):
                self._check_set(s, f"{label} {i}")
        if self.forever_obstacle is not None:
            self._check_set(self.forever_obstacle, "forever_obstacle")
        for ns in self.named_states:
            if len(ns.state) != n or not self._inside_domain(ns.state):
                raise ValueError(f"named state {ns.name!r} {list(ns.state)} must have {n} entries inside the grid")

    def _inside_domain(self, point: Sequence[float]) -> bool:
        return bool(self.grid.contains(torch.tensor([list(point)], dtype=torch.float64))[0])

    def _check_set(self, s: ImplicitSet, label: str) -> None:
        n = self.dynamics.state_dim
        if any(not 0 <= d < n for d in s.dims()):
            raise ValueError(f"{label} {s!r} uses dims {list(s.dims())}, the state has dims 0..{n - 1}")
        if not self._holds_a_node(s):
            raise ValueError(f"{label} {s!r} contains no node of the grid [{list(self.grid.lo)}, {list(self.grid.hi)}]")

    def _holds_a_node(self, s: ImplicitSet) -> bool:
        """Whether ``s`` contains a node of the grid: first among at most :data:`CHECK_NODES` evenly strided nodes,
        then chunk by chunk, so that even a grid too large to hold is checked without holding it."""
        grid = self.grid
        step = max(1, math.ceil((grid.num_nodes / CHECK_NODES) ** (1 / grid.ndim)))
        strides = (1,) if step == 1 else (step, 1)
        return any(bool(s.contains(chunk).any()) for k in strides for chunk in grid.node_chunks(step=k))

    # ---- derived quantities -------------------------------------------------------------------

    @property
    def num_targets(self) -> int:
        """``q1``."""
        return len(self.targets)

    @property
    def num_obstacles(self) -> int:
        """``q2`` (windowed obstacles only)."""
        return len(self.obstacles)

    def reach_horizon(self, i: int) -> float:
        """Length of target ``i``'s window (``i`` 1-based): ``t_{r,i} - t_{r,i-1}``."""
        return self.reach_times[i] - self.reach_times[i - 1]

    def avoid_horizon(self, j: int) -> float:
        """Length of obstacle ``j``'s window (``j`` 1-based)."""
        return self.avoid_times[j] - self.avoid_times[j - 1]

    @property
    def finish_frame_step(self) -> float:
        """Spacing of the ``finish`` value's frames (``finish_frame_dt``, else ``finish_horizon / 50``)."""
        return self.finish_frame_dt if self.finish_frame_dt is not None else self.finish_horizon / 50

    def poi_distance(self, states: Tensor) -> Tensor:
        """``||x[norm_dims] - p[norm_dims]||``: ``(..., n)`` -> ``(...)``."""
        poi = torch.tensor(self.poi, dtype=states.dtype, device=states.device)
        dims = list(self.norm_dims)
        return torch.linalg.vector_norm(states[..., dims] - poi[dims], dim=-1)

    def candidate_grid(self) -> Grid:
        """Grid of Algorithm 1's candidate initial states."""
        return self.candidates if self.candidates is not None else self.grid

    def all_value_names(self) -> list[str]:
        """Every value this problem has, in the order of the output files: the paper's ``reach_i``, ``avoid_j``,
        ``avoid_forever`` (with a forever obstacle), ``rclvf``, then robust mode's ``chain_i`` and ``finish``
        (which values a run reads is its mode's, :mod:`neural_ras.propagation.modes`)."""
        targets = range(1, self.num_targets + 1)
        forever = ["avoid_forever"] if self.forever_obstacle is not None else []
        avoid = [f"avoid_{j}" for j in range(1, self.num_obstacles + 1)]
        return [*(f"reach_{i}" for i in targets), *avoid, *forever, "rclvf", *(f"chain_{i}" for i in targets),
                "finish"]

    def check_value_name(self, name: str | ValueName, allow_reach_avoid: bool = False) -> ValueName:
        """Parse ``name`` and check it is a value of this problem (:meth:`all_value_names`), or ``reach_avoid``
        when allowed."""
        names = self.all_value_names() + (["reach_avoid"] if allow_reach_avoid else [])
        parsed = ValueName.parse(name)
        if str(parsed) not in names:
            raise ValueError(f"unknown value {str(parsed)!r} for problem {self.name!r}; expected one of {names}")
        return parsed

    def robust_obstacle_function(self, states: Tensor) -> Tensor | None:
        """The obstacle of the chained and finish values, ``(...)`` at ``states`` ``(..., n)`` (``>= 0``
        inside): the forever obstacle together with the strip of :data:`EDGE_CELLS` cells along every
        non-periodic face of the grid. Leaving the grid fails a state (``LEFT_GRID``), and values near
        the edge depend on the solver's ghost-cell extrapolation rather than on the dynamics, so a
        robust value must keep its states clear of the edge. None without either."""
        parts = [self.grid.edge_function(states, EDGE_CELLS)]
        if self.forever_obstacle is not None:
            parts.append(self.forever_obstacle.obstacle_function(states))
        parts = [p for p in parts if p is not None]
        if not parts:
            return None
        return parts[0] if len(parts) == 1 else torch.maximum(parts[0], parts[1])

    def value_kind(self, name: str | ValueName) -> str:
        """The kind (:data:`neural_ras.value.VALUE_KINDS`) of value ``name``: its family's, and for the chained
        and finish values ``reach_avoid`` (against :meth:`robust_obstacle_function`), or ``reach`` when the
        problem has no forever obstacle and a fully periodic grid."""
        parsed = self.check_value_name(name, allow_reach_avoid=True)
        if parsed.chained:
            robust_avoids = self.forever_obstacle is not None or len(self.grid.periodic_dims) < self.grid.ndim
            return "reach_avoid" if robust_avoids else "reach"
        return parsed.family

    def value_window(self, name: str | ValueName) -> tuple[float, float] | None:
        """The forward-time window ``[start, deadline]`` in which Algorithm 1 reads a windowed value:
        ``[t_{r,i-1}, t_{r,i}]`` for ``reach_i`` and ``chain_i``, ``[t_{a,j-1}, t_{a,j}]`` for ``avoid_j``,
        ``[t_{r,q1}, t_{r,q1} + finish_horizon]`` for ``finish``; None for the stationary values
        (``avoid_forever``, ``rclvf``) and ``reach_avoid``."""
        parsed = self.check_value_name(name, allow_reach_avoid=True)
        if parsed.family in ("reach", "chain"):
            return self.reach_times[parsed.index - 1], self.reach_times[parsed.index]
        if parsed.family == "avoid":
            return self.avoid_times[parsed.index - 1], self.avoid_times[parsed.index]
        if parsed.family == "finish":
            return self.reach_times[-1], self.reach_times[-1] + self.finish_horizon
        return None

    def value_time(self, name: str | ValueName, s: float) -> float:
        """The value time at which Algorithm 1 reads value ``name`` at forward time ``s``: ``s`` minus
        the window's deadline for ``reach_i`` / ``avoid_j``, 0 for the stationary values."""
        window = self.value_window(name)
        return 0.0 if window is None else s - window[1]

    # ---- construction from config -------------------------------------------------------------

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any], grid_overrides: Mapping[str, Any] | None = None) -> Problem:
        """Build from a mapping shaped like ``conf/problem/*.yaml`` (an OmegaConf node works).

        Every number must be finite (a NaN or infinite entry is refused by its key, e.g.
        ``problem.dynamics.params.control_bound``), and errors name the config key they concern.
        """
        cfg = to_plain(cfg)
        config_mapping("problem", cfg)
        missing = [k for k in REQUIRED_KEYS if k not in cfg]
        if missing:
            raise ValueError(f"problem config lacks {missing}; it has {sorted(cfg)}")
        unknown = sorted(set(cfg) - set(REQUIRED_KEYS) - set(OPTIONAL_KEYS))
        if unknown:
            raise ValueError(
                f"problem config has unknown keys {unknown}; expected some of {sorted(REQUIRED_KEYS + OPTIONAL_KEYS)}"
            )
        check_finite_tree("problem", cfg)
        check_finite_tree("grid", dict(grid_overrides or {}))
        system, dynamics = dynamics_from_config(cfg["dynamics"])
        grid_cfg = {**config_mapping("problem.grid", cfg["grid"]), **(grid_overrides or {})}
        grid = grid_from_config(grid_cfg, dynamics, "grid")
        candidates = cfg.get("candidates")
        if candidates is not None:
            label = "problem.candidates"
            candidates = grid_from_config(config_mapping(label, candidates), dynamics, label)
        forever = cfg.get("forever_obstacle")
        return cls(
            name=str(cfg["name"]),
            dynamics=dynamics,
            targets=sets_from_config("problem.targets", cfg["targets"]),
            reach_times=cfg["reach_times"],
            obstacles=sets_from_config("problem.obstacles", cfg.get("obstacles") or []),
            avoid_times=cfg.get("avoid_times", [0.0]),
            forever_obstacle=make_set(forever) if forever else None,
            poi=cfg["poi"],
            norm_dims=cfg.get("norm_dims", range(dynamics.state_dim)),
            gamma=cfg["gamma"],
            hat_gamma=cfg["hat_gamma"],
            grid=grid,
            rclvf_offset=cfg.get("rclvf_offset"),
            frame_dt=cfg.get("frame_dt", 0.01),
            finish_horizon=cfg.get("finish_horizon", 5.0),
            finish_frame_dt=cfg.get("finish_frame_dt"),
            candidates=candidates,
            named_states=named_states_from_config(cfg.get("named_states") or {}),
            system=system,
        )


def load_problem(name_or_path: str | Path, grid_overrides: Mapping[str, Any] | None = None) -> Problem:
    """Load a problem from a YAML file path or a shipped config name such as ``"paper_di1"``."""
    import yaml

    path = Path(name_or_path)
    if not path.suffix:
        path = config_dir() / "problem" / f"{name_or_path}.yaml"
    if not path.is_file():
        shipped = sorted(p.stem for p in (config_dir() / "problem").glob("*.yaml"))
        raise FileNotFoundError(f"no problem file {path}; shipped problems: {shipped}")
    with path.open() as fh:
        return Problem.from_config(yaml.safe_load(fh), grid_overrides)
