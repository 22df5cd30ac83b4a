"""Algorithm 1's loop (:func:`propagate`): every candidate state (once per control draw) propagated at
once, removed with a reason the moment it fails, accepted when it enters ``I_M`` after every task."""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from typing import Protocol

import torch
from torch import Tensor

from neural_ras.acs import AdmissibleSet, HalfSpace, HeldStepCache
from neural_ras.grid.value_function import GridValueFunction
from neural_ras.problem import Problem
from neural_ras.propagation.batch import Candidates, Tracks, initial_batch, per_candidate
from neural_ras.propagation.disturbances import mixed_schedule
from neural_ras.propagation.result import RASResult, Reason
from neural_ras.propagation.settings import PropagationSettings
from neural_ras.propagation.stepper import RASStepper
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


def _stabilize_start(stepper: RASStepper, candidates: Candidates, step: int) -> HalfSpace | None:
    """In the stabilize block: accept the states inside ``I_M`` (every avoid window over), remove all
    when the budget is spent, and return the remaining states' stabilize half-space (None before, and
    in robust mode, whose finish value leads instead)."""
    if step < stepper.stabilize_start:
        return None
    s = step * stepper.delta
    finished, stabilize = stepper.finishing(candidates.x, step)
    candidates.remove(finished, Reason.ACCEPTED, s)
    stabilize = stabilize.select(~finished) if stabilize is not None else None
    if step - stepper.stabilize_start >= stepper.budget_steps:
        candidates.remove(torch.ones_like(candidates.index, dtype=torch.bool), Reason.BUDGET_EXHAUSTED, s)
    return stabilize


def _admissible(
    stepper: RASStepper, candidates: Candidates, step: int, stabilize: HalfSpace | None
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


def _step(problem: Problem, stepper: RASStepper, candidates: Candidates, tracks: Tracks, step: int) -> bool:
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
    schedule = mixed_schedule(stepper, candidates.policies, candidates.policy_index, halfspaces,
                              candidates.disturbance_keys, step, x)
    points, realised = stepper.hold(x, u, schedule)
    hit = stepper.obstacle_hit(x, points, step) & ~empty
    tracks.record(candidates.index, u, realised, points[-1], empty)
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


def _run(
    problem: Problem, stepper: RASStepper, candidates: Candidates, tracks: Tracks, checks: Sequence[StepCheck]
) -> int:
    """Step until no row is left (each step's checks first), the rows in blocks of at most
    ``settings.batch_rows``; returns the number of steps taken."""
    blocks = candidates.blocks(stepper.settings.batch_rows)
    step = 0
    while blocks:
        took = False
        for block in blocks:
            for check in checks:
                block.remove(check.removals(stepper, block.x, step), check.reason, step * stepper.delta)
            if not block.empty:
                took |= _step(problem, stepper, block, tracks, step)
        blocks = [block for block in blocks if not block.empty]
        if not took:
            break
        step += 1
    return step


def propagate(
    problem: Problem,
    values: Mapping[str, ValueFunction],
    states: Tensor,
    *,
    settings: PropagationSettings | None = None,
    track: Mapping[str, Sequence[float] | Tensor] | None = None,
    checks: Sequence[StepCheck] = (),
    im_level: float | None = None,
    keys: Tensor | None = None,
    disturbance_keys: Tensor | None = None,
    disturbances: Sequence[str] | None = None,
    held_step_values: Mapping[str, GridValueFunction] | None = None,
    held_step_cache: HeldStepCache | None = None,
) -> RASResult:
    """Run Algorithm 1 on every candidate at once (``settings.draws`` times each, each draw with its own
    random stream; a candidate is accepted when any draw is).

    Args:
        problem: the RAS problem.
        values: value functions by name (see :class:`RASStepper`).
        states: ``(N, n)`` candidate initial states, inside ``problem.grid``.
        settings: propagation settings (defaults if None).
        track: named initial states whose full trajectories (step-start states, held controls and
            realised disturbances) are recorded; they are propagated in the same batch (draw 0 only)
            but are not part of ``accepted``.
        checks: extra tests (:class:`StepCheck`, e.g. :func:`neural_ras.certification.grid_checks`); at
            the start of every step, before the acceptance test, the states a check flags are removed
            with its reason; a check whose reason is ``ACCEPTED`` finishes them instead (e.g.
            :class:`neural_ras.certification.GridFinishCheck`). With none (the default) Algorithm 1
            is unchanged.
        im_level: ``I_M``'s level when already known (e.g. ``RASResult.im_level`` of an earlier run
            on the same values and settings, when re-running other seeds or states); None: see
            :class:`RASStepper`.
        keys: ``(N,)`` int64, the candidates' control random-stream keys (default: the initial states'
            own, :func:`~neural_ras.propagation.streams.state_keys`); re-running a state with the key of
            one of its draws (``RASResult.draw_keys``) repeats that draw.
        disturbance_keys: ``(N,)`` int64, the keys of the random disturbance policies (default: each
            draw's control keys), so one state can be re-run under several independent signals.
        disturbances: one disturbance policy per candidate (default: ``settings.disturbance`` for all),
            so one batch can re-run states under several adversaries; a row's run is the one it would
            have under its policy alone.
        held_step_values: grid values whose held-step margins serve the values that are not grid values
            (robust mode; see :class:`RASStepper`).
        held_step_cache: held-step bounds shared by several runs on the same values (see
            :class:`~neural_ras.acs.HeldStepCache`).

    The loop runs on torch's intra-op threads as the caller set them (``with Runtime(threads=n).in_effect():``
    around the call picks a count, :class:`~neural_ras.runtime.Runtime`).
    """
    settings = settings or PropagationSettings()
    warn_if_unconverged(values, "Algorithm 1")
    stepper = RASStepper(problem, values, settings, im_level, held_step_values, held_step_cache)
    batch = initial_batch(problem, stepper, states, track, keys, disturbance_keys, disturbances)
    n_cand = batch.states.shape[0]
    candidates = Candidates(problem.grid.wrap(batch.x), batch, stepper)
    tracks = Tracks(batch.names, batch.x, n_cand * settings.draws)
    start = time.perf_counter()
    step = _run(problem, stepper, candidates, tracks, checks)
    wall = time.perf_counter() - start
    reasons, removal_times, draw, draw_accepted = per_candidate(candidates, n_cand, settings.draws)
    return RASResult(
        states=batch.states,
        accepted=reasons == int(Reason.ACCEPTED),
        reasons=reasons,
        removal_times=removal_times,
        iterations=step,
        wall_time=wall,
        settings=settings,
        mode=stepper.mode,
        im_level=stepper.im_level,
        delta=stepper.delta,
        trajectories=tracks.trajectories(stepper, candidates),
        draw=draw,
        draw_accepted=draw_accepted,
        draw_keys=batch.keys[: n_cand * settings.draws].reshape(settings.draws, n_cand).T,
    )
