"""Certified RAS sets: Algorithm 1 with neural ACSs, every state cross-checked against grid values
(:func:`certify`), with a report of what the checks changed."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import torch
from torch import Tensor

from neural_ras.certification.checks import GRID_REASONS, grid_checks
from neural_ras.certification.settings import CertificationSettings
from neural_ras.grid.value_function import GridValueFunction
from neural_ras.io import json_ready
from neural_ras.problem import Problem
from neural_ras.propagation import EmptyIMError, PropagationSettings, RASResult, propagate
from neural_ras.propagation.modes import resolve_mode
from neural_ras.value import ValueFunction, warn_if_unconverged


def set_overlap(a: Tensor, b: Tensor) -> dict[str, float | int]:
    """Overlap of two candidate masks ``(N,)``: ``iou`` (1 when both are empty), ``only_a``, ``only_b``, ``both``."""
    if a.shape != b.shape:
        raise ValueError(f"masks of shapes {tuple(a.shape)} and {tuple(b.shape)} cannot be compared")
    a, b = a.bool().cpu(), b.bool().cpu()
    union = int((a | b).sum())
    both = int((a & b).sum())
    return {"iou": both / union if union else 1.0, "only_a": int((a & ~b).sum()), "only_b": int((~a & b).sum()),
            "both": both}


@dataclass
class CertificationReport:
    """What the grid cross-check did to a neural RAS set.

    Attributes:
        candidates: number of candidate states.
        neural_accepted: states Algorithm 1 accepts with the neural ACSs alone (no grid check).
        certified: states accepted with the grid check (the certified RAS set).
        grid_removed: states the neural ACSs alone accept that a grid check removed.
        grid_removed_reasons: those, per grid reason name.
        removed_otherwise: states the neural ACSs alone accept that the certified run removes for an
            Algorithm 1 reason (``finish = "grid"`` only: a state the neural ``I_M`` test finishes
            while the grid does not yet, whose ACS then empties).
        gained: certified states the neural ACSs alone reject (``finish = "grid"`` only: finished by
            the grid before the neural run loses them). ``neural_accepted - grid_removed -
            removed_otherwise + gained == certified``.
        grid_check_removals: every grid-check removal of the certified run per reason name, before
            Algorithm 1's own tests (most of these states the neural ACSs reject too).
        grid_im_level: ``l*_grid``; neural_im_level: ``l*`` of the neural R-CLVF (the neural-alone
            run's; with ``finish = "grid"`` the certified run does not use it), None when the
            network has no ``I_M`` (then ``neural_accepted`` is 0: the networks alone finish nothing).
        grid_only_accepted, iou, only_certified, only_grid: the certified set against the grid-only
            RAS set (Algorithm 1 with the grid ACSs), when it was given.
        settings: the tolerances.
    """

    candidates: int
    neural_accepted: int
    certified: int
    grid_removed: int
    grid_removed_reasons: dict[str, int]
    removed_otherwise: int
    gained: int
    grid_check_removals: dict[str, int]
    grid_im_level: float
    neural_im_level: float | None
    settings: CertificationSettings
    grid_only_accepted: int | None = None
    iou: float | None = None
    only_certified: int | None = None
    only_grid: int | None = None

    def to_json(self) -> dict[str, Any]:
        """The report as a JSON-ready dict."""
        out = asdict(self)
        out["settings"] = self.settings.to_json()
        return json_ready(out)


@dataclass
class CertifiedRAS:
    """The outcome of :func:`certify`.

    Attributes:
        result: the certified run (neural ACSs + grid checks); ``result.accepted`` is the certified set
            and ``result.reasons`` holds the GRID_* codes of the states the checks removed;
            ``result.im_level`` is the level of the ``I_M`` that finished the states.
        neural_accepted: ``(N,)`` bool, accepted by the neural ACSs alone.
        report: the summary.
        grid_result: the grid-only run, when given.
    """

    result: RASResult
    neural_accepted: Tensor
    report: CertificationReport
    grid_result: RASResult | None = None


@dataclass
class _NeuralAlone:
    """What the neural ACSs alone do with the candidates, as far as :func:`certify` needs it:
    ``accepted (N,)``, the level of their ``I_M`` (None when the network has none) and, for the states
    a grid check flagged, their neural-alone acceptance, reasons and removal times (None: not needed)."""

    accepted: Tensor
    im_level: float | None
    flagged_accepted: Tensor | None = None
    flagged_reasons: Tensor | None = None
    flagged_times: Tensor | None = None


def _neural_alone(
    problem: Problem,
    neural_values: Mapping[str, ValueFunction],
    grid_values: Mapping[str, GridValueFunction],
    raw: RASResult,
    flagged: Tensor,
    settings: PropagationSettings,
    certification: CertificationSettings,
    neural_result: RASResult | None,
) -> _NeuralAlone:
    """The neural-alone outcome: from ``neural_result``, from a run on every state (``finish = "grid"``),
    or from a run of the flagged states alone (``finish = "neural"``, whose certified run is the
    neural-alone run everywhere else); the grid values lend their held-step margins (robust mode)."""
    if neural_result is None and certification.finish == "grid":
        try:
            neural_result = propagate(
                problem, neural_values, raw.states, settings=settings, held_step_values=grid_values
            )
        except EmptyIMError:  # the neural R-CLVF has no I_M of its own: the networks alone finish no state
            return _NeuralAlone(torch.zeros_like(raw.accepted), None)
    if neural_result is not None:
        if neural_result.states.shape != raw.states.shape or not torch.equal(neural_result.states, raw.states):
            raise ValueError("neural_result was computed on other candidate states than the certified run")
        return _NeuralAlone(
            neural_result.accepted.clone(), neural_result.im_level, neural_result.accepted[flagged],
            neural_result.reasons[flagged], neural_result.removal_times[flagged],
        )
    out = _NeuralAlone(raw.accepted.clone(), raw.im_level)
    if bool(flagged.any()):
        alone = propagate(problem, neural_values, raw.states[flagged], settings=settings, im_level=raw.im_level,
                          held_step_values=grid_values)
        out.flagged_accepted, out.flagged_reasons = alone.accepted, alone.reasons
        out.flagged_times = alone.removal_times
        out.accepted[flagged] = alone.accepted
    return out


def _report(
    raw: RASResult,
    result: RASResult,
    flagged: Tensor,
    alone: _NeuralAlone,
    grid_im_level: float,
    certification: CertificationSettings,
    grid_result: RASResult | None,
) -> CertificationReport:
    """The :class:`CertificationReport` of a certified run ``result`` (its unedited form ``raw``)."""
    lost = flagged & alone.accepted
    raw_counts = raw.reason_counts()
    report = CertificationReport(
        candidates=int(result.accepted.numel()),
        neural_accepted=int(alone.accepted.sum()),
        certified=int(result.accepted.sum()),
        grid_removed=int(lost.sum()),
        grid_removed_reasons={r.name: int((result.reasons[lost] == int(r)).sum()) for r in GRID_REASONS},
        removed_otherwise=int((alone.accepted & ~result.accepted & ~flagged).sum()),
        gained=int((result.accepted & ~alone.accepted).sum()),
        grid_check_removals={r.name: raw_counts[r.name] for r in GRID_REASONS},
        grid_im_level=grid_im_level,
        neural_im_level=alone.im_level,
        settings=certification,
    )
    if grid_result is not None:
        overlap = set_overlap(result.accepted, grid_result.accepted)
        report.grid_only_accepted = int(grid_result.accepted.sum())
        report.iou = float(overlap["iou"])
        report.only_certified = int(overlap["only_a"])
        report.only_grid = int(overlap["only_b"])
    return report


def certify(
    problem: Problem,
    neural_values: Mapping[str, ValueFunction],
    grid_values: Mapping[str, GridValueFunction],
    states: Tensor,
    *,
    settings: PropagationSettings | None = None,
    certification: CertificationSettings | None = None,
    grid_result: RASResult | None = None,
    neural_result: RASResult | None = None,
    track: Mapping[str, Sequence[float] | Tensor] | None = None,
) -> CertifiedRAS:
    """Algorithm 1 with the ACSs of ``neural_values``, every state cross-checked against ``grid_values``.

    Args:
        problem: the RAS problem (of the neural runs: its ``hat_gamma`` sets the neural stabilize ACS).
        neural_values: the value functions whose ACSs drive the run (any :class:`ValueFunction`).
        grid_values: grid value functions of the same names (the ground truth).
        states: ``(N, n)`` candidate initial states.
        settings: propagation settings of every run.
        certification: tolerances of the checks and the finish rule.
        grid_result: the grid-only run on the same ``states`` (for the overlap figures), optional.
        neural_result: the neural-alone run (no checks) on the same ``states``, ``problem`` and
            ``settings``, optional.
        track: named states whose trajectories the certified run records (their reasons are the
            certified run's own).

    A grid check runs before Algorithm 1's own tests of a step, so it also catches states the
    neural ACSs reject later anyway. To report what the check changed, each flagged state gets
    its neural-alone outcome: from ``neural_result``, else (``finish = "neural"``) from a run of the
    flagged states alone without checks (random streams are keyed by the initial state, so that run
    equals their part of a neural-alone run). In the returned ``result`` a GRID_* reason is then left
    only on states the neural ACSs alone accept; the others carry their neural-alone reason and
    removal time. With ``finish = "grid"`` the certified set is no subset of the neural-alone one
    (the grid finishes states the neural ``I_M`` test misses), so without ``neural_result`` the
    neural-alone run is made on every state, and ``result.im_level`` is ``l*_grid`` (the ``I_M`` that
    finished the states; the run itself had no neural ``I_M`` test, ``run_im_level``). Nor does
    it need one: when the neural R-CLVF has no ``I_M`` (:class:`EmptyIMError`, e.g. a network whose
    SRCIS wrongly reaches the obstacle) the certified run still certifies what the grid confirms,
    and the report says the networks alone accept nothing; ``finish = "neural"`` raises it.
    """
    certification = certification or CertificationSettings()
    settings = settings or PropagationSettings()
    warn_if_unconverged(grid_values, "the certification")
    checks = grid_checks(problem, grid_values, certification, mode=resolve_mode(settings.mode, problem))
    raw = propagate(
        problem, neural_values, states, settings=settings, track=track, checks=checks,
        im_level=certification.run_im_level, held_step_values=grid_values,
    )
    codes = torch.tensor([int(r) for r in GRID_REASONS], device=raw.reasons.device)
    flagged = torch.isin(raw.reasons, codes)
    alone = _neural_alone(problem, neural_values, grid_values, raw, flagged, settings, certification, neural_result)
    reasons, times = raw.reasons.clone(), raw.removal_times.clone()
    if alone.flagged_accepted is not None:
        reasons[flagged] = torch.where(alone.flagged_accepted, raw.reasons[flagged], alone.flagged_reasons)
        times[flagged] = torch.where(alone.flagged_accepted, raw.removal_times[flagged], alone.flagged_times)
    grid_im_level = checks[-1].im_level
    im_level = grid_im_level if certification.finish == "grid" else raw.im_level
    result = dataclasses.replace(raw, reasons=reasons, removal_times=times, im_level=im_level)
    report = _report(raw, result, flagged, alone, grid_im_level, certification, grid_result)
    return CertifiedRAS(result, alone.accepted, report, grid_result)
