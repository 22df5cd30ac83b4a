"""Algorithm 1 of the paper, batched: every candidate initial state is propagated at once.

Forward time ``s`` starts at 0 and advances in sample-and-hold steps of length ``delta``: at the
start of each step a control is drawn from the ACS and held (with the realised disturbance) over
the step, which is integrated with ``substeps`` classic RK4 sub-steps.

* Reach-avoid block (``s < t_{r,q1}``): the ACS is the intersection of target ``i``'s reach ACS
  (value read at ``s - t_{r,i}``, ``i`` the window holding the step), obstacle ``j``'s avoid ACS
  (read at ``s - t_{a,j}``, while ``s < t_{a,q2}``) and the forever-avoid ACS.
* Stabilize-avoid block (``s >= t_{r,q1}``): windowed avoid (while open), stabilize (R-CLVF, eq.
  SCS_CLVF2) and forever avoid, until the state enters ``I_M`` (and every avoid window is over) --
  then it is ACCEPTED -- or exhausts the step budget.

A state is removed in either block as soon as its ACS is empty, it leaves the grid (or a value is
undefined there), it misses a target at its deadline (``r_i > 0`` at ``t_{r,i}``), it enters an
obstacle (``c_j > 0`` at a step or sub-step point in window ``j``, or ``c > 0`` for the forever
obstacle at any such point), or it exhausts the stabilize budget. Every removal has a :class:`Reason` and a
time. Departures from the authors' MATLAB code follow the paper (see DESIGN.md section 5).

Random numbers are a counter-based hash of ``(seed, initial-state key, step, stream)``, where the
key is a hash of the initial state's bits (:func:`state_keys`), so a state's
trajectory does not depend on which other states share the batch: batched == per-state.

Conventions: states ``(N, n)``, controls ``(N, m)``, disturbances ``(N, k)``; ``V <= 0`` is good.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field, fields
from enum import IntEnum
from typing import Any

import torch
from torch import Tensor

from neural_ras.acs import (
    SAMPLING_POLICIES,
    ACSSettings,
    AdmissibleSet,
    DynamicsTerms,
    HalfSpace,
    dynamics_terms,
    intersect,
    sample,
    stabilize_halfspace,
    tightened,
    value_halfspace,
)
from neural_ras.grid.grid import Grid
from neural_ras.problem import Problem
from neural_ras.value import ValueFunction

DISTURBANCE_POLICIES: tuple[str, ...] = ("worst_case", "uniform", "bang_bang", "zero")
_DTYPES = {"float64": torch.float64, "float32": torch.float32}


class Reason(IntEnum):
    """Why a candidate left the candidate set (ACCEPTED: it entered ``I_M`` after every task)."""

    ACCEPTED = 0
    EMPTY_ACS = 1
    LEFT_GRID = 2
    MISSED_TARGET = 3
    HIT_OBSTACLE = 4
    BUDGET_EXHAUSTED = 5
    GRID_REACH = 6  # removed by a grid cross-check (``checks`` of :func:`propagate`, :mod:`neural_ras.certification`)
    GRID_AVOID = 7
    GRID_STABILIZE = 8


@dataclass(frozen=True)
class PropagationSettings:
    """Settings of Algorithm 1.

    Attributes:
        delta: sample-and-hold step in seconds; None uses ``problem.frame_dt``. Every reach and
            avoid time must be a multiple of it.
        substeps: RK4 sub-steps per held step (the obstacles are checked at each).
        sampling: ACS sampling policy, see :func:`neural_ras.acs.sample` (``uniform`` is the paper's).
        disturbance: realised disturbance: ``worst_case`` (the ``d*`` of the active value, as in
            Algorithm 1: the first in-band value among primary, windowed avoid, forever avoid, else
            the primary), ``uniform`` (random in the box), ``bang_bang`` (a random box corner each
            step), ``zero``.
        stabilize_budget: seconds allowed in the stabilize-avoid block before BUDGET_EXHAUSTED.
        seed: seed of the control sampling.
        disturbance_seed: seed of random disturbances (None: ``seed``).
        im_refine: ``I_M``'s level is computed on the problem grid refined by this factor per dim.
        dtype, device: where the propagation runs.
        num_threads: torch intra-op CPU threads while the loop runs (restored after); None leaves
            torch's setting. The per-step tensors are small, and on a busy machine one thread is
            often much faster than several (see BENCHMARKS.md).
        acs: the band and tolerances of the ACS.
    """

    delta: float | None = None
    substeps: int = 2
    sampling: str = "uniform"
    disturbance: str = "worst_case"
    stabilize_budget: float = 30.0
    seed: int = 0
    disturbance_seed: int | None = None
    im_refine: int = 2
    dtype: str = "float64"
    device: str = "cpu"
    num_threads: int | None = None
    acs: ACSSettings = field(default_factory=ACSSettings)

    def __post_init__(self) -> None:
        if self.delta is not None and not self.delta > 0:
            raise ValueError(f"delta must be > 0 or null, got {self.delta}")
        if self.substeps < 1:
            raise ValueError(f"substeps must be >= 1, got {self.substeps}")
        if self.sampling not in SAMPLING_POLICIES:
            raise ValueError(f"unknown sampling {self.sampling!r}; expected one of {SAMPLING_POLICIES}")
        if self.disturbance not in DISTURBANCE_POLICIES:
            raise ValueError(f"unknown disturbance {self.disturbance!r}; expected one of {DISTURBANCE_POLICIES}")
        if not self.stabilize_budget > 0:
            raise ValueError(f"stabilize_budget must be > 0 seconds, got {self.stabilize_budget}")
        if self.im_refine < 1:
            raise ValueError(f"im_refine must be >= 1, got {self.im_refine}")
        if self.num_threads is not None and self.num_threads < 1:
            raise ValueError(f"num_threads must be >= 1 or null, got {self.num_threads}")
        if self.dtype not in _DTYPES:
            raise ValueError(f"unknown dtype {self.dtype!r}; expected one of {sorted(_DTYPES)}")

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any]) -> PropagationSettings:
        """Build from a flat mapping: the field names, plus the :class:`ACSSettings` fields."""
        cfg = dict(cfg)
        acs_names = {f.name for f in fields(ACSSettings)}
        acs = ACSSettings.from_config({k: cfg.pop(k) for k in list(cfg) if k in acs_names})
        known = {f.name for f in fields(cls)} - {"acs"}
        unknown = sorted(set(cfg) - known)
        if unknown:
            raise ValueError(f"unknown propagation settings {unknown}; expected some of {sorted(known | acs_names)}")
        return cls(**cfg, acs=acs)

    def to_dict(self) -> dict[str, Any]:
        """Flat JSON-ready dict (the inverse of :meth:`from_config`)."""
        out = asdict(self)
        out.update(out.pop("acs"))
        return out


def hash_uniform(seed: int, keys: Tensor, step: int, stream: int, dtype: torch.dtype) -> Tensor:
    """Counter-based uniform(0, 1) numbers (splitmix64 of the counters): ``keys (N,)`` int64 -> ``(N,)``."""
    mask64 = (1 << 64) - 1

    def signed(c: int) -> int:
        c &= mask64
        return c - (1 << 64) if c >= 1 << 63 else c

    def shr(z: Tensor, k: int) -> Tensor:
        return (z >> k) & ((1 << (64 - k)) - 1)

    z = keys.to(torch.int64) * signed(0x9E3779B97F4A7C15) + signed(
        seed * 0xD1B54A32D192ED03 + step * 0xABC98388FB8FAC03 + stream * 0x8CB92BA72F3D8DD7
    )
    z = (z ^ shr(z, 30)) * signed(0xBF58476D1CE4E5B9)
    z = (z ^ shr(z, 27)) * signed(0x94D049BB133111EB)
    z = z ^ shr(z, 31)
    return (shr(z, 11).to(dtype) + 0.5) * 2.0**-53


def state_keys(states: Tensor) -> Tensor:
    """An int64 key per state ``(N, n)`` -> ``(N,)`` from the bits of its float64 coordinates: the
    random stream of a trajectory, so equal initial states get equal streams in any batch."""
    bits = states.to(torch.float64).contiguous().view(torch.int64)
    key = torch.zeros(states.shape[0], dtype=torch.int64, device=states.device)
    for d in range(states.shape[1]):
        key = (key ^ bits[:, d]) * -7046029254386353131 + 1442695040888963407
    return key


def _steps(times: Sequence[float], delta: float, name: str) -> list[int]:
    """Times as integer step counts; each must be a multiple of ``delta``."""
    out = []
    for t in times:
        k = round(t / delta)
        if abs(k * delta - t) > 1e-9 * max(1.0, abs(t)):
            raise ValueError(f"{name} entry {t} is not a multiple of the step delta = {delta}")
        out.append(int(k))
    return out


class EmptyIMError(ValueError):
    """The R-CLVF has no ``I_M`` (its SRCIS meets the forever obstacle or the domain edge, or no value
    lies below its divergence cap), so no state can finish the stabilize phase with it."""


def compute_im_level(
    problem: Problem, rclvf: ValueFunction, refine: int = 2, dtype: torch.dtype = torch.float64
) -> float:
    """The level ``l*`` of ``I_M = {V_gamma < l*}``, from its definition.

    ``l*`` is the smallest R-CLVF value over the nodes (of ``problem.grid`` refined ``refine``
    times per dim) that lie in the forever obstacle (``c >= 0``) or on the grid's non-periodic
    boundary, so ``{V_gamma < l*}`` meets neither the obstacle nor the domain edge (nodes outside
    ``D_gamma`` bind no level below the cap). With no binding node it is the largest finite node
    value below the divergence cap.

    Raises:
        EmptyIMError: when ``l* <= 0``, i.e. the SRCIS ``{V_gamma <= 0}`` itself meets the obstacle or
            the domain edge. A sublevel set below 0 is not invariant under the stabilize ACS (inside
            the SRCIS ``dV/dt < -hat_gamma V`` lets ``V`` rise towards 0), so no ``I_M`` exists and
            Algorithm 1 could certify nothing; a too large offset ``a`` (e.g. one inflated by a
            coarse grid) is the usual cause.
    """
    grid = problem.grid
    fine = Grid(
        grid.lo,
        grid.hi,
        tuple(s * refine if grid.is_periodic(d) else (s - 1) * refine + 1 for d, s in enumerate(grid.shape)),
        grid.periodic_dims,
    )
    nodes = fine.states(dtype).reshape(-1, grid.ndim)
    cap = float(rclvf.meta.get("divergence_cap", float("inf")))
    binding_min = math.inf
    finite_max = -math.inf
    for chunk in torch.split(nodes, 1 << 18):
        values = rclvf.value(chunk, 0.0)
        finite = torch.isfinite(values) & (values < cap)
        if finite.any():
            finite_max = max(finite_max, float(values[finite].max()))
        binding = torch.zeros(chunk.shape[0], dtype=torch.bool)
        if problem.forever_obstacle is not None:
            binding |= problem.forever_obstacle.obstacle_function(chunk) >= 0
        for d in range(grid.ndim):
            if not grid.is_periodic(d):
                binding |= (chunk[:, d] <= grid.lo[d]) | (chunk[:, d] >= grid.hi[d])
        hit = binding & finite
        if hit.any():
            binding_min = min(binding_min, float(values[hit].min()))
    if math.isfinite(binding_min):
        if binding_min <= 0:
            raise EmptyIMError(
                f"I_M is empty: the R-CLVF's SRCIS {{V <= 0}} meets the forever obstacle or the domain edge "
                f"(smallest value there {binding_min:.4g} <= 0, offset a = {rclvf.meta.get('a')}); lower the "
                "R-CLVF offset a or refine the grid"
            )
        return binding_min
    if not math.isfinite(finite_max):
        raise EmptyIMError("the R-CLVF has no finite value below its divergence cap on the grid: I_M is empty")
    return finite_max


class RASStepper:
    """The step machinery of Algorithm 1 shared by :func:`propagate` and the ACS controller.

    Args:
        problem: the RAS problem.
        values: value functions by name, at least ``problem.value_names()`` (reach_i, avoid_j,
            avoid_forever, rclvf), each implementing :class:`ValueFunction`.
        settings: propagation settings.
        im_level: ``I_M``'s level if already known (else computed by :func:`compute_im_level`).
    """

    def __init__(
        self,
        problem: Problem,
        values: Mapping[str, ValueFunction],
        settings: PropagationSettings,
        im_level: float | None = None,
    ):
        self.problem = problem
        self.settings = settings
        self.dynamics = problem.dynamics
        self.dtype = _DTYPES[settings.dtype]
        self.device = torch.device(settings.device)
        self.delta = float(settings.delta if settings.delta is not None else problem.frame_dt)
        self.values = _checked_values(problem, values)
        self.reach_steps = _steps(problem.reach_times, self.delta, "reach_times")
        self.avoid_steps = _steps(problem.avoid_times, self.delta, "avoid_times")
        self.budget_steps = math.ceil(settings.stabilize_budget / self.delta - 1e-9)
        like = torch.zeros(1, dtype=self.dtype, device=self.device)
        self.u_lo, self.u_hi = self.dynamics.box("control", like)
        self.d_lo, self.d_hi = self.dynamics.box("disturbance", like)
        if im_level is None:
            im_level = compute_im_level(problem, self.values["rclvf"], settings.im_refine, self.dtype)
        self.im_level = float(im_level)

    # ---- windows ----------------------------------------------------------------------------

    def reach_window(self, step: int) -> int | None:
        """1-based target whose window holds step ``[step, step + 1) * delta``; None in the stabilize block."""
        return next((i for i in range(1, len(self.reach_steps)) if step < self.reach_steps[i]), None)

    def avoid_window(self, step: int) -> int | None:
        """1-based windowed obstacle whose window holds the step; None once every window is over."""
        return next((j for j in range(1, len(self.avoid_steps)) if step < self.avoid_steps[j]), None)

    @property
    def stabilize_start(self) -> int:
        """First step of the stabilize-avoid block (``t_{r,q1} / delta``)."""
        return self.reach_steps[-1]

    # ---- admissible controls ----------------------------------------------------------------

    def stabilize_constraint(self, states: Tensor, terms: DynamicsTerms | None = None) -> HalfSpace:
        """The R-CLVF's stabilize half-space at ``states``."""
        return stabilize_halfspace(
            "rclvf", self.dynamics, self.values["rclvf"], states, self.problem.hat_gamma, self.settings.acs, terms
        )

    def constraints(self, states: Tensor, step: int, stabilize: HalfSpace | None = None) -> list[HalfSpace]:
        """Every half-space of Algorithm 1 at step ``step``, the primary one (reach or stabilize) first."""
        s = step * self.delta
        terms = dynamics_terms(self.dynamics, states)
        i = self.reach_window(step)
        if i is not None:
            out = [self._banded(f"reach_{i}", states, s, terms)]
        else:
            out = [stabilize if stabilize is not None else self.stabilize_constraint(states, terms)]
        j = self.avoid_window(step)
        if j is not None:
            out.append(self._banded(f"avoid_{j}", states, s, terms))
        if self.problem.forever_obstacle is not None:
            out.append(self._banded("avoid_forever", states, s, terms))
        return out

    def value_time(self, name: str, s: float) -> float:
        """The value time at which value ``name`` is read at forward time ``s``: ``s - t_{r,i}`` for
        ``reach_i``, ``s - t_{a,j}`` for ``avoid_j``, 0 for the stationary ones."""
        family, _, index = name.rpartition("_")
        if family == "reach" and index.isdigit():
            return s - self.problem.reach_times[int(index)]
        if family == "avoid" and index.isdigit():
            return s - self.problem.avoid_times[int(index)]
        return 0.0

    def _banded(self, name: str, states: Tensor, s: float, terms: DynamicsTerms) -> HalfSpace:
        acs = self.settings.acs
        t = self.value_time(name, s)
        return value_halfspace(name, self.dynamics, self.values[name], states, t, self.delta, acs, terms)

    def admissible(self, halfspaces: Sequence[HalfSpace]) -> AdmissibleSet:
        """Intersection of the half-spaces with the control box."""
        return intersect(halfspaces, self.u_lo, self.u_hi, self.settings.acs)

    def choose_control(
        self, aset: AdmissibleSet, halfspaces: Sequence[HalfSpace], keys: Tensor, step: int, policy: str | None = None
    ) -> Tensor:
        """A control from the ACS by the sampling policy: ``(N, m)``."""
        policy = policy or self.settings.sampling
        direction = halfspaces[0].a
        if policy == "value_optimal":
            return sample(aset, policy, aset.vertices.new_zeros(aset.valid.shape), direction)
        tight = self.admissible(tightened(halfspaces))
        uniforms = torch.stack(
            [hash_uniform(self.settings.seed, keys, step, v, self.dtype) for v in range(tight.vertices.shape[1])], -1
        )
        chosen = sample(tight, policy, uniforms, direction)
        if not tight.empty.any():
            return chosen
        fallback = sample(aset, "value_optimal", uniforms, direction)
        return torch.where(tight.empty.unsqueeze(-1), fallback, chosen)

    def disturbance(
        self, halfspaces: Sequence[HalfSpace], keys: Tensor, step: int, policy: str | None = None
    ) -> Tensor:
        """The realised disturbance for the step: ``(N, k)``."""
        policy = policy or self.settings.disturbance
        k = self.dynamics.disturbance_dim
        n_states = keys.shape[0]
        if k == 0 or policy == "zero":
            return torch.zeros(n_states, k, dtype=self.dtype, device=self.device)
        if policy == "worst_case":
            chosen = halfspaces[0].worst_disturbance
            taken = halfspaces[0].active.clone()
            for hs in halfspaces[1:]:
                use = hs.active & ~taken
                chosen = torch.where(use.unsqueeze(-1), hs.worst_disturbance, chosen)
                taken |= use
            return chosen
        seed = self.settings.seed if self.settings.disturbance_seed is None else self.settings.disturbance_seed
        draws = torch.stack([hash_uniform(seed, keys, step, 1000 + c, self.dtype) for c in range(k)], -1)
        if policy == "bang_bang":
            draws = (draws > 0.5).to(self.dtype)
        return self.d_lo + draws * (self.d_hi - self.d_lo)

    # ---- motion and real constraints --------------------------------------------------------

    def hold(self, states: Tensor, controls: Tensor, disturbances: Tensor) -> Tensor:
        """Integrate one held step with RK4: the points after each sub-step, ``(substeps, N, n)``."""
        h = self.delta / self.settings.substeps
        dyn = self.dynamics.dynamics
        d = disturbances if disturbances.shape[-1] > 0 else None
        points = []
        x = states
        for _ in range(self.settings.substeps):
            k1 = dyn(x, controls, d)
            k2 = dyn(x + 0.5 * h * k1, controls, d)
            k3 = dyn(x + 0.5 * h * k2, controls, d)
            k4 = dyn(x + h * k3, controls, d)
            x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
            points.append(x)
        return self.problem.grid.wrap(torch.stack(points))

    def obstacle_hit(self, start: Tensor, points: Tensor, step: int) -> Tensor:
        """Whether the step's start or any sub-step point lies in an active obstacle: ``(N,)`` bool."""
        path = torch.cat([start.unsqueeze(0), points])
        hit = torch.zeros(start.shape[0], dtype=torch.bool, device=start.device)
        j = self.avoid_window(step)
        if j is not None:
            hit |= (self.problem.obstacles[j - 1].obstacle_function(path) > 0).any(0)
        if self.problem.forever_obstacle is not None:
            hit |= (self.problem.forever_obstacle.obstacle_function(path) > 0).any(0)
        return hit

    def deadline_target(self, step: int) -> int | None:
        """1-based target whose deadline is the end of step ``step``, if any."""
        return next((i for i in range(1, len(self.reach_steps)) if step + 1 == self.reach_steps[i]), None)


def _checked_values(problem: Problem, values: Mapping[str, ValueFunction]) -> dict[str, ValueFunction]:
    """Check names, kinds and horizons of the value functions against the problem."""
    expected = {"reach": "reach", "avoid": "avoid", "avoid_forever": "avoid_forever", "rclvf": "rclvf"}
    missing = [name for name in problem.value_names() if name not in values]
    if missing:
        raise ValueError(f"value functions {missing} are missing; got {sorted(values)}, need {problem.value_names()}")
    out: dict[str, ValueFunction] = {}
    for name in problem.value_names():
        vf = values[name]
        family = name if name in expected else name.rsplit("_", 1)[0]
        if vf.kind != expected[family]:
            raise ValueError(f"value {name!r} has kind {vf.kind!r}, expected {expected[family]!r}")
        if family in ("reach", "avoid"):
            idx = int(name.rsplit("_", 1)[1])
            need = problem.reach_horizon(idx) if family == "reach" else problem.avoid_horizon(idx)
            if vf.horizon < need - 1e-9:
                raise ValueError(f"value {name!r} has horizon {vf.horizon}, its window needs {need}")
        out[name] = vf
    return out


@dataclass
class Trajectory:
    """One tracked state's sample-and-hold trajectory.

    Attributes:
        times: ``(K + 1,)`` forward times of the step starts (and the final point).
        states: ``(K + 1, n)``.
        controls: ``(K, m)`` the held controls.
        reason: how it ended.
        end_time: forward time of acceptance or removal.
    """

    times: Tensor
    states: Tensor
    controls: Tensor
    reason: Reason
    end_time: float

    def to_json(self) -> dict[str, Any]:
        return {
            "initial_state": self.states[0].tolist(),
            "outcome": "success" if self.reason == Reason.ACCEPTED else "failure",
            "reason": self.reason.name,
            "end_time": self.end_time,
            "final_state": self.states[-1].tolist(),
            "steps": int(self.controls.shape[0]),
        }


@dataclass
class RASResult:
    """The outcome of Algorithm 1.

    Attributes:
        states: ``(N, n)`` candidate initial states.
        accepted: ``(N,)`` bool, the under-approximated RAS set.
        reasons: ``(N,)`` int64 :class:`Reason` codes.
        removal_times: ``(N,)`` forward time of removal (of acceptance for accepted states).
        iterations: number of sample-and-hold steps run (the paper's "total iteration").
        wall_time: seconds spent in the loop (I_M level excluded).
        settings: what was used.
        im_level: ``l*`` of ``I_M = {V_gamma < l*}``.
        delta: the step used.
        trajectories: tracked states by name.
    """

    states: Tensor
    accepted: Tensor
    reasons: Tensor
    removal_times: Tensor
    iterations: int
    wall_time: float
    settings: PropagationSettings
    im_level: float
    delta: float
    trajectories: dict[str, Trajectory] = field(default_factory=dict)

    def reason_counts(self) -> dict[str, int]:
        """Number of candidates per reason name."""
        counts = torch.bincount(self.reasons, minlength=len(Reason))
        return {r.name: int(counts[r]) for r in Reason}

    def to_json(self) -> dict[str, Any]:
        return {
            "candidates": int(self.accepted.numel()),
            "accepted": int(self.accepted.sum()),
            "iterations": self.iterations,
            "propagation_seconds": self.wall_time,
            "reasons": self.reason_counts(),
            "im_level": self.im_level,
            "delta": self.delta,
            "settings": self.settings.to_dict(),
            "trajectories": {name: tr.to_json() for name, tr in self.trajectories.items()},
        }


def propagate(
    problem: Problem,
    values: Mapping[str, ValueFunction],
    states: Tensor,
    settings: PropagationSettings | None = None,
    track: Mapping[str, Sequence[float] | Tensor] | None = None,
    checks: Sequence[Any] = (),
    im_level: float | None = None,
) -> RASResult:
    """Run Algorithm 1 on every candidate at once.

    Args:
        problem: the RAS problem.
        values: value functions by name (see :class:`RASStepper`).
        states: ``(N, n)`` candidate initial states, inside ``problem.grid``.
        settings: propagation settings (defaults if None).
        track: named initial states whose full trajectories (states and controls) are recorded;
            they are propagated in the same batch but are not part of ``accepted``.
        checks: extra tests (e.g. :func:`neural_ras.certification.grid_checks`), each with a
            ``reason`` (:class:`Reason`) and ``removals(stepper, states, step) -> (N,) bool``; at the
            start of every step, before the acceptance test, the states a check flags are removed
            with its reason; a check whose reason is ``ACCEPTED`` finishes them instead (e.g.
            :class:`neural_ras.certification.GridFinishCheck`). With none (the default) Algorithm 1
            is unchanged.
        im_level: ``I_M``'s level when already known (e.g. ``RASResult.im_level`` of an earlier run
            on the same values and settings, when re-running other seeds or states); None computes it
            with :func:`compute_im_level`.
    """
    settings = settings or PropagationSettings()
    threads = torch.get_num_threads()
    if settings.num_threads is not None:
        torch.set_num_threads(settings.num_threads)
    try:
        return _propagate(problem, values, states, settings, track, checks, im_level)
    finally:
        torch.set_num_threads(threads)


def _propagate(
    problem: Problem,
    values: Mapping[str, ValueFunction],
    states: Tensor,
    settings: PropagationSettings,
    track: Mapping[str, Sequence[float] | Tensor] | None,
    checks: Sequence[Any] = (),
    im_level: float | None = None,
) -> RASResult:
    stepper = RASStepper(problem, values, settings, im_level)
    n = problem.dynamics.state_dim
    states = torch.as_tensor(states, dtype=stepper.dtype, device=stepper.device)
    if states.ndim != 2 or states.shape[-1] != n or states.shape[0] == 0:
        raise ValueError(f"candidate states must be a non-empty (N, {n}) array, got {tuple(states.shape)}")
    names = list(track or {})
    extra = [torch.as_tensor(track[k], dtype=stepper.dtype, device=stepper.device).reshape(n) for k in names]
    x = torch.cat([states, *(e.unsqueeze(0) for e in extra)]) if extra else states
    outside = ~problem.grid.contains(x)
    if outside.any():
        bad = x[outside][0].tolist()
        raise ValueError(
            f"{int(outside.sum())} initial states lie outside the grid, e.g. {bad}; grid is "
            f"[{list(problem.grid.lo)}, {list(problem.grid.hi)}]"
        )
    total = x.shape[0]
    n_cand = states.shape[0]
    reasons = torch.full((total,), -1, dtype=torch.int64, device=stepper.device)
    end_times = torch.full((total,), math.nan, dtype=stepper.dtype, device=stepper.device)
    index = torch.arange(total, device=stepper.device)
    keys = state_keys(x)
    tracked_path: dict[int, list[Tensor]] = {n_cand + i: [x[n_cand + i]] for i in range(len(names))}
    tracked_u: dict[int, list[Tensor]] = {n_cand + i: [] for i in range(len(names))}
    x = problem.grid.wrap(x)

    def remove(mask: Tensor, reason: Reason, when: float) -> None:
        nonlocal x, index, keys
        if mask.any():
            reasons[index[mask]] = int(reason)
            end_times[index[mask]] = when
            keep = ~mask
            x, index, keys = x[keep], index[keep], keys[keep]

    start = time.perf_counter()
    step = 0
    while index.numel() > 0:
        s = step * stepper.delta
        for check in checks:
            remove(check.removals(stepper, x, step), check.reason, s)
        if index.numel() == 0:
            break
        stabilize = None
        if step >= stepper.stabilize_start:
            stabilize = stepper.stabilize_constraint(x)
            finished = (stabilize.values < stepper.im_level) & (stepper.avoid_window(step) is None)
            remove(finished, Reason.ACCEPTED, s)
            stabilize = stabilize.select(~finished)
            if step - stepper.stabilize_start >= stepper.budget_steps:
                remove(torch.ones_like(index, dtype=torch.bool), Reason.BUDGET_EXHAUSTED, s)
            if index.numel() == 0:
                break
        halfspaces = stepper.constraints(x, step, stabilize)
        aset = stepper.admissible(halfspaces)
        empty = aset.empty
        if 4 * int(empty.sum()) > empty.numel():
            remove(empty, Reason.EMPTY_ACS, s)
            if index.numel() == 0:
                break
            keep = ~empty
            halfspaces = [hs.select(keep) for hs in halfspaces]
            aset = AdmissibleSet(aset.vertices[keep], aset.valid[keep], aset.empty[keep])
            empty = aset.empty
        u = stepper.choose_control(aset, halfspaces, keys, step)
        d = stepper.disturbance(halfspaces, keys, step)
        points = stepper.hold(x, u, d)
        hit = stepper.obstacle_hit(x, points, step) & ~empty
        for pos in ((index >= n_cand) & ~empty).nonzero().flatten().tolist():
            tracked_u[int(index[pos])].append(u[pos])
            tracked_path[int(index[pos])].append(points[-1, pos])
        x = points[-1]
        step += 1
        code = torch.full_like(index, -1)
        code[empty] = int(Reason.EMPTY_ACS)
        code[hit] = int(Reason.HIT_OBSTACLE)
        code[(code < 0) & ~problem.grid.contains(x)] = int(Reason.LEFT_GRID)
        target = stepper.deadline_target(step - 1)
        if target is not None:
            code[(code < 0) & (problem.targets[target - 1].target_function(x) > 0)] = int(Reason.MISSED_TARGET)
        removed = code >= 0
        if removed.any():
            late = (code == int(Reason.LEFT_GRID)) | (code == int(Reason.MISSED_TARGET))
            reasons[index[removed]] = code[removed]
            end_times[index[removed]] = torch.where(late[removed], step * stepper.delta, s).to(end_times.dtype)
            keep = ~removed
            x, index, keys = x[keep], index[keep], keys[keep]
    wall = time.perf_counter() - start

    trajectories = {}
    for i, name in enumerate(names):
        row = n_cand + i
        path = torch.stack(tracked_path[row])
        controls = torch.stack(tracked_u[row]) if tracked_u[row] else path.new_zeros(0, problem.dynamics.control_dim)
        times = torch.arange(path.shape[0], dtype=stepper.dtype) * stepper.delta
        trajectories[name] = Trajectory(times, path, controls, Reason(int(reasons[row])), float(end_times[row]))
    return RASResult(
        states=states,
        accepted=reasons[:n_cand] == int(Reason.ACCEPTED),
        reasons=reasons[:n_cand],
        removal_times=end_times[:n_cand],
        iterations=step,
        wall_time=wall,
        settings=settings,
        im_level=stepper.im_level,
        delta=stepper.delta,
        trajectories=trajectories,
    )
