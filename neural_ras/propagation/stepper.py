"""The step machinery of Algorithm 1 (:class:`RASStepper`): windows, half-spaces, controls,
disturbances, the held RK4 step and the real obstacle checks, shared by :func:`propagate` and the
ACS controller."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import torch
from torch import Tensor

from neural_ras.acs import (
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
from neural_ras.dtypes import torch_dtype
from neural_ras.problem import Problem
from neural_ras.propagation.im_level import compute_im_level
from neural_ras.propagation.settings import PropagationSettings
from neural_ras.propagation.streams import hash_uniform
from neural_ras.value import ValueFunction, ValueName


def _steps(times: Sequence[float], delta: float, name: str) -> list[int]:
    """Times as integer step counts; each must be a multiple of ``delta``."""
    out = []
    for t in times:
        k = round(t / delta)
        if abs(k * delta - t) > 1e-9 * max(1.0, abs(t)):
            raise ValueError(f"{name} entry {t} is not a multiple of the step delta = {delta}")
        out.append(int(k))
    return out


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
        self.dtype = torch_dtype(settings.dtype)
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
            "rclvf", self.dynamics, self.values["rclvf"], states, hat_gamma=self.problem.hat_gamma,
            settings=self.settings.acs, terms=terms,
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

    def _banded(self, name: str, states: Tensor, s: float, terms: DynamicsTerms) -> HalfSpace:
        """The banded half-space of value ``name`` at forward time ``s`` (read at its value time)."""
        return value_halfspace(
            name, self.dynamics, self.values[name], states, t=self.problem.value_time(name, s), delta=self.delta,
            settings=self.settings.acs, terms=terms,
        )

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
    missing = [name for name in problem.value_names() if name not in values]
    if missing:
        raise ValueError(f"value functions {missing} are missing; got {sorted(values)}, need {problem.value_names()}")
    out: dict[str, ValueFunction] = {}
    for name in problem.value_names():
        vf = values[name]
        expected = ValueName.parse(name).kind
        if vf.kind != expected:
            raise ValueError(f"value {name!r} has kind {vf.kind!r}, expected {expected!r}")
        window = problem.value_window(name)
        if window is not None and vf.horizon < window[1] - window[0] - 1e-9:
            raise ValueError(f"value {name!r} has horizon {vf.horizon}, its window needs {window[1] - window[0]}")
        out[name] = vf
    return out
