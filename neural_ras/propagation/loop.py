"""Algorithm 1's loop (:func:`propagate`): every candidate state propagated at once, removed with a
reason the moment it fails, accepted when it enters ``I_M`` after every task."""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from typing import Protocol

import torch
from torch import Tensor

from neural_ras.acs import AdmissibleSet, HalfSpace
from neural_ras.problem import Problem
from neural_ras.propagation.result import RASResult, Reason, Trajectory
from neural_ras.propagation.settings import PropagationSettings
from neural_ras.propagation.stepper import RASStepper
from neural_ras.propagation.streams import state_keys
from neural_ras.value import ValueFunction, warn_if_unconverged


class StepCheck(Protocol):
    """An extra test of :func:`propagate`, run at the start of every step on the remaining states.

    Attributes:
        reason: the :class:`Reason` its removals get; ``ACCEPTED`` finishes the flagged states instead.
    """

    reason: Reason

    def removals(self, stepper: RASStepper, states: Tensor, step: int) -> Tensor:
        """``(N,)`` bool: the states ``(N, n)`` the check flags at step ``step``."""
        ...


class _Candidates:
    """The states still propagating: their current points ``x``, rows in the batch (``index``) and
    random-stream keys, and every row's reason code and removal time so far (-1 / NaN: still in)."""

    def __init__(self, x: Tensor, stepper: RASStepper) -> None:
        total = x.shape[0]
        self.reasons = torch.full((total,), -1, dtype=torch.int64, device=stepper.device)
        self.end_times = torch.full((total,), math.nan, dtype=stepper.dtype, device=stepper.device)
        self.index = torch.arange(total, device=stepper.device)
        self.keys = state_keys(x)
        self.x = x

    @property
    def empty(self) -> bool:
        return self.index.numel() == 0

    def keep(self, keep: Tensor) -> None:
        self.x, self.index, self.keys = self.x[keep], self.index[keep], self.keys[keep]

    def remove(self, mask: Tensor, reason: Reason, when: float) -> None:
        """Remove the states ``mask`` flags with ``reason`` at forward time ``when``."""
        if mask.any():
            self.reasons[self.index[mask]] = int(reason)
            self.end_times[self.index[mask]] = when
            self.keep(~mask)

    def remove_coded(self, code: Tensor, start: float, end: float) -> None:
        """Remove every state with a code ``>= 0``: at the step's ``end`` when it left the grid or missed
        its target there, at its ``start`` otherwise (an empty ACS, an obstacle hit during the step)."""
        removed = code >= 0
        if removed.any():
            late = (code == int(Reason.LEFT_GRID)) | (code == int(Reason.MISSED_TARGET))
            self.reasons[self.index[removed]] = code[removed]
            self.end_times[self.index[removed]] = torch.where(late[removed], end, start).to(self.end_times.dtype)
            self.keep(~removed)


class _Tracks:
    """The recorded trajectories of the tracked states (rows ``first, first + 1, ...`` of the batch)."""

    def __init__(self, names: Sequence[str], x: Tensor, first: int) -> None:
        self.names = list(names)
        self.first = first
        self.paths: dict[int, list[Tensor]] = {first + i: [x[first + i]] for i in range(len(self.names))}
        self.controls: dict[int, list[Tensor]] = {first + i: [] for i in range(len(self.names))}

    def record(self, index: Tensor, controls: Tensor, end_points: Tensor, empty: Tensor) -> None:
        """Append the held control and the end point of every tracked state that took the step."""
        for pos in ((index >= self.first) & ~empty).nonzero().flatten().tolist():
            self.controls[int(index[pos])].append(controls[pos])
            self.paths[int(index[pos])].append(end_points[pos])

    def trajectories(self, stepper: RASStepper, candidates: _Candidates, control_dim: int) -> dict[str, Trajectory]:
        out = {}
        for i, name in enumerate(self.names):
            row = self.first + i
            path = torch.stack(self.paths[row])
            controls = torch.stack(self.controls[row]) if self.controls[row] else path.new_zeros(0, control_dim)
            times = torch.arange(path.shape[0], dtype=stepper.dtype) * stepper.delta
            reason = Reason(int(candidates.reasons[row]))
            out[name] = Trajectory(times, path, controls, reason, float(candidates.end_times[row]))
        return out


def _initial_batch(
    problem: Problem, stepper: RASStepper, states: Tensor, track: Mapping[str, Sequence[float] | Tensor] | None
) -> tuple[Tensor, Tensor, list[str]]:
    """``(candidates (N, n), batch (N + T, n), tracked names)``: the candidates checked, the tracked
    states appended, everything inside the grid."""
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
    return states, x, names


def _stabilize_start(stepper: RASStepper, candidates: _Candidates, step: int) -> HalfSpace | None:
    """In the stabilize block: accept the states inside ``I_M`` (every avoid window over), remove all
    when the budget is spent, and return the remaining states' stabilize half-space (None before)."""
    if step < stepper.stabilize_start:
        return None
    s = step * stepper.delta
    stabilize = stepper.stabilize_constraint(candidates.x)
    finished = (stabilize.values < stepper.im_level) & (stepper.avoid_window(step) is None)
    candidates.remove(finished, Reason.ACCEPTED, s)
    stabilize = stabilize.select(~finished)
    if step - stepper.stabilize_start >= stepper.budget_steps:
        candidates.remove(torch.ones_like(candidates.index, dtype=torch.bool), Reason.BUDGET_EXHAUSTED, s)
    return stabilize


def _admissible(
    stepper: RASStepper, candidates: _Candidates, step: int, stabilize: HalfSpace | None
) -> tuple[list[HalfSpace], AdmissibleSet]:
    """The step's half-spaces and ACS; when over a quarter of the sets are empty, those states are
    removed (EMPTY_ACS) at once and the batch compacted (else they ride along, masked, to the codes)."""
    halfspaces = stepper.constraints(candidates.x, step, stabilize)
    aset = stepper.admissible(halfspaces)
    empty = aset.empty
    if 4 * int(empty.sum()) > empty.numel():
        candidates.remove(empty, Reason.EMPTY_ACS, step * stepper.delta)
        keep = ~empty
        halfspaces = [hs.select(keep) for hs in halfspaces]
        aset = AdmissibleSet(aset.vertices[keep], aset.valid[keep], aset.empty[keep])
    return halfspaces, aset


def _step(problem: Problem, stepper: RASStepper, candidates: _Candidates, tracks: _Tracks, step: int) -> bool:
    """One sample-and-hold step of the remaining states (after the step's checks): finish, draw a
    control, hold it, remove the failures. False when no state was left to take the step."""
    s = step * stepper.delta
    stabilize = _stabilize_start(stepper, candidates, step)
    if candidates.empty:
        return False
    halfspaces, aset = _admissible(stepper, candidates, step, stabilize)
    if candidates.empty:
        return False
    x, empty = candidates.x, aset.empty
    u = stepper.choose_control(aset, halfspaces, candidates.keys, step)
    d = stepper.disturbance(halfspaces, candidates.keys, step)
    points = stepper.hold(x, u, d)
    hit = stepper.obstacle_hit(x, points, step) & ~empty
    tracks.record(candidates.index, u, points[-1], empty)
    candidates.x = x = points[-1]
    code = torch.full_like(candidates.index, -1)
    code[empty] = int(Reason.EMPTY_ACS)
    code[hit] = int(Reason.HIT_OBSTACLE)
    code[(code < 0) & ~problem.grid.contains(x)] = int(Reason.LEFT_GRID)
    target = stepper.deadline_target(step)
    if target is not None:
        code[(code < 0) & (problem.targets[target - 1].target_function(x) > 0)] = int(Reason.MISSED_TARGET)
    candidates.remove_coded(code, s, (step + 1) * stepper.delta)
    return True


def propagate(
    problem: Problem,
    values: Mapping[str, ValueFunction],
    states: Tensor,
    *,
    settings: PropagationSettings | None = None,
    track: Mapping[str, Sequence[float] | Tensor] | None = None,
    checks: Sequence[StepCheck] = (),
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
        checks: extra tests (:class:`StepCheck`, e.g. :func:`neural_ras.certification.grid_checks`); at
            the start of every step, before the acceptance test, the states a check flags are removed
            with its reason; a check whose reason is ``ACCEPTED`` finishes them instead (e.g.
            :class:`neural_ras.certification.GridFinishCheck`). With none (the default) Algorithm 1
            is unchanged.
        im_level: ``I_M``'s level when already known (e.g. ``RASResult.im_level`` of an earlier run
            on the same values and settings, when re-running other seeds or states); None computes it
            with :func:`~neural_ras.propagation.im_level.compute_im_level`.
    """
    settings = settings or PropagationSettings()
    warn_if_unconverged(values, "Algorithm 1")
    threads = torch.get_num_threads()
    if settings.num_threads is not None:
        torch.set_num_threads(settings.num_threads)
    try:
        stepper = RASStepper(problem, values, settings, im_level)
        states, x, names = _initial_batch(problem, stepper, states, track)
        n_cand = states.shape[0]
        candidates = _Candidates(x, stepper)
        tracks = _Tracks(names, x, n_cand)
        candidates.x = problem.grid.wrap(x)
        start = time.perf_counter()
        step = 0
        while not candidates.empty:
            for check in checks:
                candidates.remove(check.removals(stepper, candidates.x, step), check.reason, step * stepper.delta)
            if candidates.empty or not _step(problem, stepper, candidates, tracks, step):
                break
            step += 1
        wall = time.perf_counter() - start
    finally:
        torch.set_num_threads(threads)
    return RASResult(
        states=states,
        accepted=candidates.reasons[:n_cand] == int(Reason.ACCEPTED),
        reasons=candidates.reasons[:n_cand],
        removal_times=candidates.end_times[:n_cand],
        iterations=step,
        wall_time=wall,
        settings=settings,
        im_level=stepper.im_level,
        delta=stepper.delta,
        trajectories=tracks.trajectories(stepper, candidates, problem.dynamics.control_dim),
    )
