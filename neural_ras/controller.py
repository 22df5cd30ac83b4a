"""The ACS controller on its own: the paper's control signal synthesis process (CSSP).

Given value functions, :class:`ACSController` returns an admissible control for a batch of states
at a forward time ``s`` -- the same ACS as Algorithm 1 (reach-avoid block for ``s < t_{r,q1}``,
stabilize-avoid block after; in robust mode the finish value's ACS until the state is inside ``I_M``,
the R-CLVF's stabilize ACS from then on, which keeps it there) -- and runs closed-loop
sample-and-hold rollouts from any initial states under a chosen disturbance policy. Unlike
Algorithm 1 a rollout removes nothing: where the ACS is empty the CSSP "picks from U", here the HJ
optimal control of the primary value, and the rollout records that it happened.

:meth:`ACSController.from_ras_run` rebuilds exactly the controller that certified a ``neural-ras-ras``
run (:mod:`neural_ras.controller_spec`), and :meth:`ACSController.keys_for` gives each accepted
initial state its certified random stream (its control draw): replayed along the run's own
disturbance it reproduces the run's trajectories, and from an accepted state it completes the task.

It reuses :class:`neural_ras.propagation.RASStepper` for the ACS, sampling, disturbances and RK4.
Conventions: states ``(N, n)``, controls ``(N, m)``, forward time ``s >= 0``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import Tensor

from neural_ras.acs import HalfSpace
from neural_ras.controller_spec import accepted_draws, load_run_files
from neural_ras.grid.value_function import GridValueFunction
from neural_ras.problem import Problem
from neural_ras.propagation import PropagationSettings, RASStepper, state_keys
from neural_ras.propagation.disturbances import schedule_for
from neural_ras.value import ValueFunction


@dataclass
class ControlDecision:
    """Controls ``(N, m)`` and whether each state's ACS was empty (``(N,)`` bool: fallback used)."""

    controls: Tensor
    empty: Tensor


@dataclass
class Rollout:
    """A closed-loop rollout.

    Attributes:
        times: ``(K + 1,)`` forward times.
        states: ``(K + 1, N, n)``.
        controls: ``(K, N, m)``.
        empty_acs: ``(K, N)`` bool, the ACS was empty at the step start (fallback control used).
        obstacle_hit: ``(K, N)`` bool, an active obstacle was entered during the step.
        in_im: ``(K + 1, N)`` bool, inside ``I_M = {V_gamma < l*}``.
        rclvf: ``(K + 1, N)`` the R-CLVF along the rollout.
    """

    times: Tensor
    states: Tensor
    controls: Tensor
    empty_acs: Tensor
    obstacle_hit: Tensor
    in_im: Tensor
    rclvf: Tensor


class ACSController:
    """Admissible controls from the ACS (the CSSP).

    Args:
        problem: the RAS problem.
        values: value functions by name (the mode's ``value_names()``).
        settings: propagation settings (mode, step, band, sampling, disturbance, seed).
        im_level: the ``I_M`` level (default: as :class:`~neural_ras.propagation.RASStepper` finds it).
        held_step_values: grid values lending their held-step margins to non-grid values (robust mode).
    """

    def __init__(
        self,
        problem: Problem,
        values: Mapping[str, ValueFunction],
        settings: PropagationSettings | None = None,
        im_level: float | None = None,
        held_step_values: Mapping[str, GridValueFunction] | None = None,
    ):
        self.problem = problem
        self.stepper = RASStepper(problem, values, settings or PropagationSettings(), im_level, held_step_values)
        self._certified: dict[int, int] = {}

    @classmethod
    def from_ras_run(cls, output_dir: str | Path) -> ACSController:
        """The controller that certified the ``neural-ras-ras`` run in ``output_dir`` (its
        ``controller.json`` and ``ras.npz``): the same values (grid files or networks), chained values,
        held-step margins, settings, ``I_M`` level and each accepted state's control draw. The run's files
        are checked first (:func:`~neural_ras.controller_spec.load_run_files`: its manifest's digests, every
        field, the files against each other); a ValueError names the file and field that fail."""
        files = load_run_files(output_dir)
        spec = files.spec
        if spec.mode == "sound":
            raise ValueError(f"{output_dir} holds a sound run, whose controller is the proven table: "
                             "neural_ras.certification.proof.ProvenController.from_ras_run")
        problem, values, settings, grid_values = spec.build()
        controller = cls(problem, values, settings, spec.im_level, grid_values)
        states, keys = accepted_draws(files.arrays)
        own = state_keys(states.to(torch.float64))
        controller._certified = dict(zip(own.tolist(), keys.tolist(), strict=True))
        return controller

    @property
    def values(self) -> Mapping[str, ValueFunction]:
        """The value functions whose ACSs the controller draws from."""
        return self.stepper.values

    @property
    def im_level(self) -> float:
        """``l*`` of ``I_M = {V_gamma < l*}``."""
        return self.stepper.im_level

    @property
    def delta(self) -> float:
        """The sample-and-hold step."""
        return self.stepper.delta

    def keys_for(self, initial_states: Tensor) -> Tensor:
        """Each accepted initial state's certified random-stream key (its control draw), ``(N,)`` int64;
        a ValueError names a state that is not an accepted state of the run."""
        x = self._as_states(initial_states)
        own = state_keys(x).tolist()
        missing = [i for i, key in enumerate(own) if key not in self._certified]
        if missing:
            raise ValueError(
                f"{len(missing)} of {len(own)} states are not accepted states of the run (e.g. "
                f"{x[missing[0]].tolist()}); only those have a certified control draw"
            )
        return torch.tensor([self._certified[key] for key in own], dtype=torch.int64)

    def _step_index(self, s: float) -> int:
        if s < 0:
            raise ValueError(f"forward time s must be >= 0, got {s}")
        return int(s / self.delta + 1e-9)

    def _as_states(self, states: Tensor) -> Tensor:
        n = self.problem.dynamics.state_dim
        x = torch.as_tensor(states, dtype=self.stepper.dtype, device=self.stepper.device)
        x = x.reshape(1, n) if x.ndim == 1 else x
        if x.ndim != 2 or x.shape[-1] != n:
            raise ValueError(f"states must be (N, {n}) or ({n},), got {tuple(x.shape)}")
        return x

    def control(self, states: Tensor, s: float, keys: Tensor | None = None) -> ControlDecision:
        """An admissible control at forward time ``s`` for states ``(N, n)`` (or one state ``(n,)``).

        ``keys`` (``(N,)`` int64) name the random stream of each state (default: the states' own
        :func:`neural_ras.propagation.state_keys`; :meth:`keys_for` gives the certified ones).
        """
        x = self._as_states(states)
        step = self._step_index(s)
        return self._decide(x, step, state_keys(x) if keys is None else keys)[0]

    def _choose(self, x: Tensor, halfspaces: list[HalfSpace], keys: Tensor, step: int) -> ControlDecision:
        """A control from the half-spaces' ACS, the primary value's HJ optimal control where it is empty."""
        st = self.stepper
        aset = st.admissible(halfspaces)
        u = st.choose_control(aset, halfspaces, keys, step)
        a = torch.nan_to_num(halfspaces[0].a)
        optimal = torch.where(a > 0, st.u_lo, torch.where(a < 0, st.u_hi, 0.5 * (st.u_lo + st.u_hi)))
        return ControlDecision(torch.where(aset.empty.unsqueeze(-1), optimal, u), aset.empty)

    def _decide(self, x: Tensor, step: int, keys: Tensor) -> tuple[ControlDecision, list[HalfSpace]]:
        st = self.stepper
        inside = self._stabilizing(x, step)
        if not bool(inside.any()):
            halfspaces = st.constraints(x, step)
            return self._choose(x, halfspaces, keys, step), halfspaces
        stabilize = [st.stabilize_constraint(x), *st.constraints(x, step)[1:]]
        if bool(inside.all()):
            return self._choose(x, stabilize, keys, step), stabilize
        finish = st.constraints(x, step)
        first, second = self._choose(x, finish, keys, step), self._choose(x, stabilize, keys, step)
        pick = inside.unsqueeze(-1)
        decision = ControlDecision(torch.where(pick, second.controls, first.controls),
                                   torch.where(inside, second.empty, first.empty))
        return decision, [_mixed(a, b, inside) for a, b in zip(finish, stabilize, strict=True)]

    def _stabilizing(self, x: Tensor, step: int) -> Tensor:
        """``(N,)`` bool: the states whose control comes from the stabilize ACS where the mode's finish value
        leads the stabilize block (robust mode): those inside ``I_M`` in the block, and every state once the
        finish window is over. Without a finish value (paper mode) the stabilize block always uses it,
        through the stepper's own constraints."""
        st = self.stepper
        none = torch.zeros(x.shape[0], dtype=torch.bool, device=x.device)
        if st.mode.finish_value is None or step < st.stabilize_start:
            return none
        if step - st.stabilize_start >= st.budget_steps:
            return ~none
        return st.values["rclvf"].value(x, 0.0).to(x.device) < st.im_level

    def rollout(
        self,
        initial_states: Tensor,
        duration: float,
        disturbance: str | None = None,
        seed: int | None = None,
        keys: Tensor | None = None,
    ) -> Rollout:
        """Closed-loop sample-and-hold rollout for ``duration`` seconds from ``initial_states`` ``(N, n)``.

        Args:
            initial_states: start states at ``s = 0``.
            duration: seconds (rounded up to whole steps).
            disturbance: realised disturbance policy (default: the settings').
            seed: disturbance seed (default: the settings').
            keys: the control random streams ``(N,)`` (default: the states' own; :meth:`keys_for`
                gives the certified ones); the random disturbance policies use them too.
        """
        x = self._as_states(initial_states)
        if not duration > 0:
            raise ValueError(f"duration must be > 0, got {duration}")
        st = self.stepper
        if seed is not None:
            st = RASStepper(self.problem, st.values, dataclasses.replace(st.settings, disturbance_seed=seed),
                            im_level=st.im_level, held_step_values=st.held_step_sources)
        steps = math.ceil(duration / self.delta - 1e-9)
        keys = state_keys(x) if keys is None else keys
        path, controls, empty, hits, rclvf = [x], [], [], [], [st.values["rclvf"].value(x, 0.0)]
        for step in range(steps):
            decision, halfspaces = self._decide(x, step, keys)
            schedule = schedule_for(st, disturbance or st.settings.disturbance, halfspaces, keys, step, x)
            points, _ = st.hold(x, decision.controls, schedule)
            hits.append(st.obstacle_hit(x, points, step))
            x = points[-1]
            path.append(x)
            controls.append(decision.controls)
            empty.append(decision.empty)
            rclvf.append(st.values["rclvf"].value(x, 0.0))
        values = torch.stack(rclvf)
        return Rollout(
            times=torch.arange(steps + 1, dtype=st.dtype) * self.delta,
            states=torch.stack(path),
            controls=torch.stack(controls),
            empty_acs=torch.stack(empty),
            obstacle_hit=torch.stack(hits),
            in_im=values < st.im_level,
            rclvf=values,
        )


def _mixed(first: HalfSpace, second: HalfSpace, pick: Tensor) -> HalfSpace:
    """Row-wise ``second`` where ``pick``, else ``first`` (their worst disturbances drive the worst-case policy)."""
    column = pick.unsqueeze(-1)
    return HalfSpace(
        first.name if not bool(pick.all()) else second.name,
        torch.where(column, second.a, first.a),
        torch.where(pick, second.b, first.b),
        torch.where(pick, second.active, first.active),
        torch.where(pick, second.empty, first.empty),
        torch.where(pick, second.values, first.values),
        torch.where(column, second.worst_disturbance, first.worst_disturbance),
        torch.where(pick, second.tightening, first.tightening),
    )
