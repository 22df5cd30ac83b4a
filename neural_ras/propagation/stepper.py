"""The step machinery of Algorithm 1 (:class:`RASStepper`): windows and phases, half-spaces, controls,
the held RK4 step and the real obstacle checks, shared by :func:`propagate` and the ACS controller.

Which values lead each phase, the stabilize block's budget, the default step and sampling and whether
held-step margins apply are the run's mode's (:mod:`neural_ras.propagation.modes`): the stepper asks
its :class:`~neural_ras.propagation.modes.Mode` and never tests a mode's name. Every mode accepts a
state once it enters ``I_M`` after every task.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence

import torch
from torch import Tensor

from neural_ras.acs import (
    AdmissibleSet,
    DynamicsTerms,
    HalfSpace,
    HeldStepBound,
    HeldStepCache,
    dynamics_terms,
    intersect,
    sample,
    stabilize_halfspace,
    tightened,
    value_halfspace,
)
from neural_ras.budgets import check_steps
from neural_ras.domain import StencilCache
from neural_ras.dtypes import torch_dtype
from neural_ras.grid.value_function import GridValueFunction
from neural_ras.problem import Problem
from neural_ras.propagation.im_level import compute_im_level
from neural_ras.propagation.modes import Mode, resolve_mode
from neural_ras.propagation.settings import PropagationSettings
from neural_ras.propagation.streams import hash_uniform
from neural_ras.sets import ImplicitSet
from neural_ras.value import ValueFunction, storage_error, value_at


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
        values: value functions by name, at least the mode's ``value_names()``, each implementing
            :class:`ValueFunction`.
        settings: propagation settings (``settings.mode`` names the mode, :func:`resolve_mode`).
        im_level: ``I_M``'s level if already known (else the mode's ``known_im_level``, e.g. the finish
            value's ``meta['im_level']`` in robust mode, or computed by :func:`compute_im_level`).
        held_step_values: grid values by name whose held-step margins bound the values that are not grid
            values themselves (robust mode: a certified neural run passes the grid values).
        held_step_cache: held-step bounds shared with other runs on the same values (their pooled frames
            kept), e.g. the falsification gate's re-runs; None: this stepper's own, which keeps no frames.
    """

    def __init__(
        self,
        problem: Problem,
        values: Mapping[str, ValueFunction],
        settings: PropagationSettings,
        im_level: float | None = None,
        held_step_values: Mapping[str, GridValueFunction] | None = None,
        held_step_cache: HeldStepCache | None = None,
    ):
        self.problem = problem
        self.settings = settings
        self.mode: Mode = resolve_mode(settings.mode, problem)
        if self.mode.proves:
            raise ValueError(f"ras.mode={self.mode.name} is proven, not propagated: its set and controller come from "
                             "neural_ras.certification.proof.prove_run (neural-ras-ras ras.mode=sound)")
        self.policy = settings.checked_sampling(self.mode.sampling(settings.sampling))
        self.dynamics = problem.dynamics
        self.dtype = torch_dtype(settings.dtype)
        self.device = torch.device(settings.device)
        self.delta = self.mode.delta(settings.delta)
        self.values = _checked_values(problem, values, self.mode)
        self.reach_steps = _steps(problem.reach_times, self.delta, "reach_times")
        self.avoid_steps = _steps(problem.avoid_times, self.delta, "avoid_times")
        self.budget_steps = math.ceil(self.mode.stabilize_budget(settings.stabilize_budget) / self.delta - 1e-9)
        check_steps(self.reach_steps[-1] + self.budget_steps, "Algorithm 1",
                    f"raise the step delta={self.delta:g} (PropagationSettings.delta; null: the mode's)")
        like = torch.zeros(1, dtype=self.dtype, device=self.device)
        self.u_lo, self.u_hi = self.dynamics.box("control", like)
        self.d_lo, self.d_hi = self.dynamics.box("disturbance", like)
        if im_level is None:
            im_level = self.mode.known_im_level(self.values)
            if im_level is None:
                im_level = compute_im_level(problem, self.values["rclvf"], settings.im_refine, self.dtype)
            # a value kept rounded (ValueStorage float32) accepts a state inside I_M of the solved value only
            im_level = float(im_level) - storage_error(self.values["rclvf"])
        self.im_level = float(im_level)
        self.held_step_sources = dict(held_step_values or {})
        self.held_step_cache = held_step_cache or HeldStepCache(budget_bytes=0)
        self._held: dict[str, HeldStepBound | None] = {}
        self.stencils = StencilCache()
        """The interpolation stencils of the step's states, shared by every grid value read at them."""

    # ---- windows and phases ---------------------------------------------------------------------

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

    def in_finish_window(self, step: int) -> bool:
        """Whether step ``step`` lies in the stabilize block's budget and the mode has a finish value to lead it."""
        finish = self.mode.finish_value is not None
        return finish and self.stabilize_start <= step < self.stabilize_start + self.budget_steps

    def phase_values(self, step: int) -> tuple[str, str | None]:
        """``(primary, following)``: the value whose half-space leads step ``step`` and the value of the
        next phase (None in the last): the mode's target value of the step's window and of the next one
        (the finish value after the last target, if the mode has one); in the stabilize block the finish
        value within its budget, else ``rclvf`` (its stabilize half-space)."""
        i = self.reach_window(step)
        if i is None:
            return (self.mode.finish_value if self.in_finish_window(step) else "rclvf"), None
        if i < self.problem.num_targets:
            return self.mode.target_value(i), self.mode.target_value(i + 1)
        return self.mode.target_value(i), self.mode.finish_value

    def active_obstacles(self, step: int) -> list[ImplicitSet]:
        """The obstacles the step must avoid: the windowed one whose window holds it, the forever one."""
        j = self.avoid_window(step)
        out = [self.problem.obstacles[j - 1]] if j is not None else []
        return out + ([self.problem.forever_obstacle] if self.problem.forever_obstacle is not None else [])

    # ---- admissible controls ----------------------------------------------------------------

    def stabilize_constraint(self, states: Tensor, terms: DynamicsTerms | None = None) -> HalfSpace:
        """The R-CLVF's stabilize half-space at ``states``."""
        return stabilize_halfspace(
            "rclvf", self.dynamics, self.values["rclvf"], states, hat_gamma=self.problem.hat_gamma,
            settings=self.settings.acs, terms=terms, stencils=self.stencils,
        )

    def finishing(self, states: Tensor, step: int) -> tuple[Tensor, HalfSpace | None]:
        """At a step of the stabilize-avoid block: which states are inside ``I_M`` with every avoid window
        over (``(N,)`` bool), and the stabilize half-space the step's ACS uses (None where the mode's
        finish value leads the block instead)."""
        closed = self.avoid_window(step) is None
        if self.mode.finish_value is not None:
            return (value_at(self.values["rclvf"], states, 0.0, self.stencils) < self.im_level) & closed, None
        stabilize = self.stabilize_constraint(states)
        return (stabilize.values < self.im_level) & closed, stabilize

    def constraints(self, states: Tensor, step: int, stabilize: HalfSpace | None = None) -> list[HalfSpace]:
        """Every half-space of Algorithm 1 at step ``step``, the primary one (reach or stabilize) first."""
        s = step * self.delta
        terms = dynamics_terms(self.dynamics, states)
        primary, _ = self.phase_values(step)
        if primary == "rclvf":
            out = [stabilize if stabilize is not None else self.stabilize_constraint(states, terms)]
        else:
            out = [self._banded(primary, states, self.problem.value_time(primary, s), terms)]
        j = self.avoid_window(step)
        if j is not None:
            out.append(self._banded(f"avoid_{j}", states, self.problem.value_time(f"avoid_{j}", s), terms))
        if self.problem.forever_obstacle is not None and self.mode.reads_forever_avoid:
            out.append(self._banded("avoid_forever", states, 0.0, terms))
        return out

    def held_step_bound(self, name: str) -> HeldStepBound | None:
        """The held-step margin of value ``name`` (None where the mode applies none, with
        ``acs.held_step_margins`` off, or without a grid value to take it from)."""
        if not self.mode.held_step_margins(self.settings.acs):
            return None
        if name not in self._held:
            source = self.values[name] if self.values[name].grid is not None else None
            source = self.held_step_sources.get(name, source)
            self._held[name] = None if source is None else self.held_step_cache.bound(source, self.dynamics, self.delta)
        return self._held[name]

    def _banded(self, name: str, states: Tensor, t: float, terms: DynamicsTerms) -> HalfSpace:
        """The banded half-space of value ``name`` at value time ``t``, with its held-step margin where the
        mode applies one (:meth:`held_step_bound`)."""
        bound = self.held_step_bound(name)
        return value_halfspace(
            name, self.dynamics, self.values[name], states, t=t, delta=self.delta, settings=self.settings.acs,
            terms=terms, step_variation=None if bound is None else bound.variation(states, t, self.stencils),
            stencils=self.stencils,
        )

    def admissible(self, halfspaces: Sequence[HalfSpace]) -> AdmissibleSet:
        """Intersection of the half-spaces with the control box."""
        return intersect(halfspaces, self.u_lo, self.u_hi, self.settings.acs)

    def sampling(self, step: int) -> str:
        """The sampling policy of step ``step``: the run's (the settings', ``auto`` resolved by the mode), or
        what the mode uses instead in the stabilize block (:meth:`Mode.step_sampling`)."""
        return self.mode.step_sampling(self.policy, step >= self.stabilize_start)

    def choose_control(
        self, aset: AdmissibleSet, halfspaces: Sequence[HalfSpace], keys: Tensor, step: int, policy: str | None = None
    ) -> Tensor:
        """A control from the ACS by the sampling policy (default: :meth:`sampling`): ``(N, m)``."""
        policy = policy or self.sampling(step)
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

    # ---- motion and real constraints --------------------------------------------------------

    def hold(
        self, states: Tensor, controls: Tensor, disturbance: Callable[[int, Tensor], Tensor]
    ) -> tuple[Tensor, Tensor]:
        """Integrate one held step with RK4, the disturbance of sub-step ``i`` starting at ``x`` being
        ``disturbance(i, x)`` ``(N, k)``: the points after each sub-step ``(substeps, N, n)`` and the
        realised disturbances ``(substeps, N, k)``."""
        h = self.delta / self.settings.substeps
        k = self.dynamics.disturbance_dim
        points, realised = [], []
        x = states
        for i in range(self.settings.substeps):
            d = disturbance(i, x) if k > 0 else None
            x = self.dynamics.rk4_step(x, controls, d, h)
            points.append(x)
            realised.append(d if d is not None else states.new_zeros(states.shape[0], 0))
        return self.problem.grid.wrap(torch.stack(points)), torch.stack(realised)

    def obstacle_hit(self, start: Tensor, points: Tensor, step: int) -> Tensor:
        """Whether the step's start or any sub-step point lies in an active obstacle: ``(N,)`` bool."""
        path = torch.cat([start.unsqueeze(0), points])
        hit = torch.zeros(start.shape[0], dtype=torch.bool, device=start.device)
        for obstacle in self.active_obstacles(step):
            hit |= (obstacle.obstacle_function(path) > 0).any(0)
        return hit

    def deadline_target(self, step: int) -> int | None:
        """1-based target whose deadline is the end of step ``step``, if any."""
        return next((i for i in range(1, len(self.reach_steps)) if step + 1 == self.reach_steps[i]), None)


def _checked_values(problem: Problem, values: Mapping[str, ValueFunction], mode: Mode) -> dict[str, ValueFunction]:
    """Check names, kinds and horizons of the value functions against the problem and mode."""
    names = mode.value_names()
    missing = [name for name in names if name not in values]
    if missing:
        raise ValueError(f"value functions {missing} are missing; got {sorted(values)}, need {names} ({mode.name} "
                         "mode's values: neural-ras-grid solves them; PropagationSettings(mode=...) picks the mode)")
    out: dict[str, ValueFunction] = {}
    for name in names:
        vf = values[name]
        expected = problem.value_kind(name)
        if vf.kind != expected:
            raise ValueError(f"value {name!r} has kind {vf.kind!r}, expected {expected!r}")
        window = problem.value_window(name)
        if window is not None and vf.horizon < window[1] - window[0] - 1e-9:
            raise ValueError(f"value {name!r} has horizon {vf.horizon}, its window needs {window[1] - window[0]}")
        out[name] = vf
    return out
