"""The ACS controller on its own: the paper's control signal synthesis process (CSSP).

Given value functions, :class:`ACSController` returns an admissible control for a batch of states
at a forward time ``s`` -- the same ACS as Algorithm 1 (reach-avoid block for ``s < t_{r,q1}``,
stabilize-avoid block after) -- and runs closed-loop sample-and-hold rollouts from any initial
states under a chosen disturbance policy. Unlike Algorithm 1 a rollout removes nothing: where the
ACS is empty the CSSP "picks from U", here the HJ optimal control of the primary value (reach,
else the R-CLVF), and the rollout records that it happened.

It reuses :class:`neural_ras.propagation.RASStepper` for the ACS, sampling, disturbances and RK4.
Conventions: states ``(N, n)``, controls ``(N, m)``, forward time ``s >= 0``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass

import torch
from torch import Tensor

from neural_ras.problem import Problem
from neural_ras.propagation import PropagationSettings, RASStepper, state_keys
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
        values: value functions by name (``problem.value_names()``).
        settings: propagation settings (step, band, sampling, disturbance, seed).
    """

    def __init__(
        self, problem: Problem, values: Mapping[str, ValueFunction], settings: PropagationSettings | None = None
    ):
        self.problem = problem
        self.stepper = RASStepper(problem, values, settings or PropagationSettings())

    @property
    def delta(self) -> float:
        """The sample-and-hold step."""
        return self.stepper.delta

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
        :func:`neural_ras.propagation.state_keys`).
        """
        x = self._as_states(states)
        step = self._step_index(s)
        return self._decide(x, step, state_keys(x) if keys is None else keys)[0]

    def _decide(self, x: Tensor, step: int, keys: Tensor) -> tuple[ControlDecision, list]:
        st = self.stepper
        halfspaces = st.constraints(x, step)
        aset = st.admissible(halfspaces)
        u = st.choose_control(aset, halfspaces, keys, step)
        a = torch.nan_to_num(halfspaces[0].a)
        optimal = torch.where(a > 0, st.u_lo, torch.where(a < 0, st.u_hi, 0.5 * (st.u_lo + st.u_hi)))
        u = torch.where(aset.empty.unsqueeze(-1), optimal, u)
        return ControlDecision(u, aset.empty), halfspaces

    def rollout(
        self, initial_states: Tensor, duration: float, disturbance: str | None = None, seed: int | None = None
    ) -> Rollout:
        """Closed-loop sample-and-hold rollout for ``duration`` seconds from ``initial_states`` ``(N, n)``.

        Args:
            initial_states: start states at ``s = 0``.
            duration: seconds (rounded up to whole steps).
            disturbance: realised disturbance policy (default: the settings').
            seed: disturbance seed (default: the settings').
        """
        x = self._as_states(initial_states)
        if not duration > 0:
            raise ValueError(f"duration must be > 0, got {duration}")
        st = self.stepper
        if seed is not None:
            st = RASStepper(
                self.problem,
                st.values,
                dataclasses.replace(st.settings, disturbance_seed=seed),
                im_level=st.im_level,
            )
        steps = math.ceil(duration / self.delta - 1e-9)
        keys = state_keys(x)
        path, controls, empty, hits, rclvf = [x], [], [], [], [st.values["rclvf"].value(x, 0.0)]
        for step in range(steps):
            decision, halfspaces = self._decide(x, step, keys)
            d = st.disturbance(halfspaces, keys, step, disturbance)
            points = st.hold(x, decision.controls, d)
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
