"""Certified RAS sets: Algorithm 1 with neural ACSs, cross-checked step by step against grid values.

A trained network may be wrong; what neural_ras certifies must not be. :func:`certify` runs
Algorithm 1 (:func:`neural_ras.propagation.propagate`) with the admissible control sets of the
neural value functions and, inside the same batched loop, removes every state whose trajectory
the grid value functions (the ground truth) do not confirm. At the start of every step, at forward
time ``s`` and the state ``x = x(s)`` of each remaining trajectory:

* reach (:class:`GridReachCheck`, reason ``GRID_REACH``): for every target ``i`` whose window
  ``[t_{r,i-1}, t_{r,i}]`` holds ``s`` (its deadline included), ``V_{r,i}(x, s - t_{r,i}) <= tol``;
* avoid (:class:`GridAvoidCheck`, ``GRID_AVOID``): for the windowed obstacle ``j`` whose window
  ``[t_{a,j-1}, t_{a,j}]`` holds ``s``, ``V_{a,j}(x, s - t_{a,j}) <= tol``, and for the forever
  obstacle ``V_a^inf(x) <= tol`` at every step;
* finish (:attr:`CertificationSettings.finish`): a state is accepted only where the grid R-CLVF
  places it in the grid's ``I_M``: ``V_gamma(x) < l*_grid + tol`` with ``V_gamma(x)`` finite and
  below its divergence cap (in the stabilize block, every avoid window over).

  - ``finish = "grid"`` (default, :class:`GridFinishCheck`, reason ``ACCEPTED``): the grid decides
    when a state finishes, at the first step it places the state in its ``I_M``; the neural
    R-CLVF only drives the stabilize ACS (the run's own ``I_M`` test is switched off,
    ``im_level = -inf``). A state the neural R-CLVF calls finished but the grid does not keeps
    propagating within the step budget instead of being removed.
  - ``finish = "neural"`` (:class:`GridStabilizeCheck`, ``GRID_STABILIZE``): Algorithm 1's own
    test, neural ``V_gamma(x) < l*_neural``, finishes the state, and the grid removes the finished
    states outside its ``I_M``. The neural ``l*`` is the network's smallest value on the obstacle
    and domain-edge nodes, so one bad node or a network trained with another offset ``a`` (DI problem
    2's: ``a = 0.12`` against the grid's 0.01, its values about 0.11 lower) moves it, and a state
    the grid does not confirm at that step is lost.

  Both accept only states the grid places in its ``I_M``. ``grid`` certifies every state ``neural``
  certifies (their trajectories agree up to the step ``neural`` accepts it, where ``grid``'s test
  holds too), at that step or earlier. :class:`GridFinishCheck` uses :func:`propagate`'s ``checks``
  hook with the reason ``ACCEPTED``: the states it flags leave the candidate set accepted.

The checks run batched inside :func:`propagate` through its ``checks`` hook: once per check and
step on the remaining states, no trajectory stored; the finish check runs last, after the reach
and avoid checks of the same step. The real target and obstacle checks of Algorithm 1 stay as they
are. Signs: ``V <= 0`` is good for every kind; value time ``t <= 0``. Shapes: states ``(N, n)``,
masks ``(N,)``.

Robustness: :func:`certified_robustness` re-runs the certified procedure (neural ACSs and the grid
checks, the finish rule included) on the certified states under other disturbance realisations.

Tolerance (:class:`CertificationSettings`): grid values are known at nodes only, and multilinear
interpolation of a Lipschitz value can be off by up to the value's variation across the cell
(at a kink), plus the scheme's own error, which is of the same order on the grids used here. The
tolerance of each check is therefore local,
``tol(x) = cells * sum_d |dV/dx_d(x)| h_d + abs_tol`` with ``h_d`` the grid spacing and
``dV/dx`` the grid value's interpolated gradient: ``cells = 1`` (default) accepts a neural claim
the grid misses by at most one cell's worth of value change. ``cells = 0, abs_tol = 0`` is the
strict check. The same rule applies to the ``I_M`` level.

Diagnosis: :func:`explain_rejections` re-runs chosen states (e.g. those the grid-only run accepts
and the certified run rejects) with their trajectories recorded and tabulates, per state, the
reason and time of the removal, the half-space that emptied and how (above the band, an infeasible
half-space, their intersection), and the neural against the grid value, slack and gradient there
(:class:`RejectionTable`; ``scripts/bench_neural_ras.py --diagnose``).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, fields
from typing import Any

import torch
from torch import Tensor

from neural_ras.acs import dynamics_terms, intersect, row_dot, step_change_bound
from neural_ras.grid.value_function import GridValueFunction
from neural_ras.problem import Problem
from neural_ras.propagation import (
    EmptyIMError,
    PropagationSettings,
    RASResult,
    RASStepper,
    Reason,
    compute_im_level,
    propagate,
)
from neural_ras.robustness import RobustnessReport, check_robustness
from neural_ras.value import ValueFunction

GRID_REASONS: tuple[Reason, ...] = (Reason.GRID_REACH, Reason.GRID_AVOID, Reason.GRID_STABILIZE)
FINISH_RULES: tuple[str, ...] = ("grid", "neural")


@dataclass(frozen=True)
class CertificationSettings:
    """Tolerances of the grid cross-check (see the module docstring).

    Attributes:
        cells: ``>= 0``, the local tolerance in cells: ``tol(x) = cells * sum_d |dV/dx_d(x)| h_d + abs_tol``.
        abs_tol: ``>= 0``, an absolute floor of the tolerance (rounding of level-riding trajectories).
        im_refine: the grid ``I_M`` level ``l*_grid`` is computed (:func:`compute_im_level`) on the
            problem grid refined this many times per dim (``>= 1``).
        finish: ``"grid"`` (the grid's ``I_M`` test finishes a state) or ``"neural"`` (the neural
            ``I_M`` test finishes it and the grid removes the unconfirmed ones), see the module docstring.
    """

    cells: float = 1.0
    abs_tol: float = 1e-6
    im_refine: int = 2
    finish: str = "grid"

    def __post_init__(self) -> None:
        for name in ("cells", "abs_tol"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ValueError(f"CertificationSettings.{name} must be a finite number >= 0, got {value!r}")
        if not (isinstance(self.im_refine, int) and self.im_refine >= 1):
            raise ValueError(f"CertificationSettings.im_refine must be an integer >= 1, got {self.im_refine!r}")
        if self.finish not in FINISH_RULES:
            raise ValueError(f"CertificationSettings.finish must be one of {FINISH_RULES}, got {self.finish!r}")

    @property
    def run_im_level(self) -> float | None:
        """The ``im_level`` the certified :func:`propagate` runs with: ``-inf`` for ``finish = "grid"``
        (no neural ``I_M`` test; :class:`GridFinishCheck` accepts), None (the neural ``l*``) for ``"neural"``."""
        return -math.inf if self.finish == "grid" else None

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any] | None) -> CertificationSettings:
        """Build from a mapping with some of the field names (unknown keys are an error)."""
        cfg = dict(cfg or {})
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(cfg) - known)
        if unknown:
            raise ValueError(f"unknown certification settings {unknown}; expected some of {sorted(known)}")
        return cls(**cfg)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def value_and_tolerance(
    value_function: GridValueFunction, states: Tensor, t: float, settings: CertificationSettings
) -> tuple[Tensor, Tensor]:
    """``(V(x, t), tol(x))`` from one :meth:`~GridValueFunction.evaluate`, with
    ``tol(x) = cells * sum_d |dV/dx_d(x)| h_d + abs_tol``: ``(N, n)`` -> ``(N,)``, ``(N,)`` (NaN off the grid)."""
    values, grad, _ = value_function.evaluate(states, t)
    spacing = torch.tensor(value_function.grid.spacings, dtype=grad.dtype, device=grad.device)
    return values, settings.cells * row_dot(grad.abs(), spacing) + settings.abs_tol


def confirmed(
    value_function: GridValueFunction, states: Tensor, t: float, level: float, settings: CertificationSettings
) -> Tensor:
    """Whether the grid confirms ``V(x, t) <= level`` within the tolerance: ``(N,)`` bool (False off the grid)."""
    values, tol = value_and_tolerance(value_function, states, t, settings)
    return (values <= level + tol).to(states.device)


def _unconfirmed_in_windows(
    values: Mapping[str, GridValueFunction],
    prefix: str,
    window_steps: Sequence[int],
    window_times: Sequence[float],
    stepper: RASStepper,
    states: Tensor,
    step: int,
    settings: CertificationSettings,
) -> Tensor:
    """``(N,)`` bool: states where some window ``i`` holding ``step`` (its deadline included) has the grid's
    ``<prefix>_i`` value, read at ``s - t_i``, not confirmed ``<= 0``."""
    bad = torch.zeros(states.shape[0], dtype=torch.bool, device=states.device)
    s = step * stepper.delta
    for i in range(1, len(window_steps)):
        if window_steps[i - 1] <= step <= window_steps[i]:
            bad |= ~confirmed(values[f"{prefix}_{i}"], states, s - window_times[i], 0.0, settings)
    return bad


class GridReachCheck:
    """``V_{r,i}(x(s), s - t_{r,i}) <= tol`` for every target ``i`` whose window (deadline included) holds ``s``."""

    reason = Reason.GRID_REACH

    def __init__(self, values: Mapping[str, GridValueFunction], settings: CertificationSettings) -> None:
        self.values = values
        self.settings = settings

    def removals(self, stepper: RASStepper, states: Tensor, step: int) -> Tensor:
        """``(N,)`` bool: the states the grid does not confirm at step ``step``."""
        return _unconfirmed_in_windows(
            self.values, "reach", stepper.reach_steps, stepper.problem.reach_times, stepper, states, step, self.settings
        )


class GridAvoidCheck:
    """``V_{a,j}(x(s), s - t_{a,j}) <= tol`` while window ``j`` holds ``s``; ``V_a^inf(x(s)) <= tol`` always."""

    reason = Reason.GRID_AVOID

    def __init__(self, values: Mapping[str, GridValueFunction], settings: CertificationSettings) -> None:
        self.values = values
        self.settings = settings

    def removals(self, stepper: RASStepper, states: Tensor, step: int) -> Tensor:
        """``(N,)`` bool: the states the grid does not confirm at step ``step``."""
        bad = _unconfirmed_in_windows(
            self.values, "avoid", stepper.avoid_steps, stepper.problem.avoid_times, stepper, states, step, self.settings
        )
        if stepper.problem.forever_obstacle is not None:
            bad |= ~confirmed(self.values["avoid_forever"], states, 0.0, 0.0, self.settings)
        return bad


def in_grid_im(rclvf: GridValueFunction, states: Tensor, im_level: float, settings: CertificationSettings) -> Tensor:
    """Whether the grid R-CLVF places ``states`` ``(N, n)`` in its ``I_M``: ``V_gamma(x) < l*_grid + tol(x)``,
    finite and below ``meta['divergence_cap']``; ``(N,)`` bool (False off the grid)."""
    cap = float(rclvf.meta.get("divergence_cap", math.inf))
    values, tol = value_and_tolerance(rclvf, states, 0.0, settings)
    return ((values < im_level + tol) & (values < cap) & torch.isfinite(values)).to(states.device)


def _stabilizing(stepper: RASStepper, step: int) -> bool:
    """Whether step ``step`` may finish states: the stabilize block, every avoid window over."""
    return step >= stepper.stabilize_start and stepper.avoid_window(step) is None


class _GridIMCheck:
    """What both finish rules' checks hold: the grid R-CLVF and the level of its ``I_M``.

    Args:
        rclvf: the grid R-CLVF.
        im_level: ``l*_grid``, the level of the grid's ``I_M``.
        settings: tolerances.
    """

    def __init__(self, rclvf: GridValueFunction, im_level: float, settings: CertificationSettings) -> None:
        self.rclvf = rclvf
        self.im_level = float(im_level)
        self.settings = settings


class GridFinishCheck(_GridIMCheck):
    """``finish = "grid"``: accept (reason ``ACCEPTED``) the states the grid places in its ``I_M``
    (:func:`in_grid_im`) at a step of the stabilize block after every avoid window.

    Must run after the reach and avoid checks (as in :func:`grid_checks`), so a state is accepted
    only at a step whose reach check (the last deadline included) and avoid check it passed.
    """

    reason = Reason.ACCEPTED

    def removals(self, stepper: RASStepper, states: Tensor, step: int) -> Tensor:
        """``(N,)`` bool: the states that finish at step ``step``."""
        if not _stabilizing(stepper, step):
            return torch.zeros(states.shape[0], dtype=torch.bool, device=states.device)
        return in_grid_im(self.rclvf, states, self.im_level, self.settings)


class GridStabilizeCheck(_GridIMCheck):
    """``finish = "neural"``: at the step the run would accept a state (neural ``V_gamma < l*``, every
    avoid window over), the grid R-CLVF must place it in the grid's ``I_M`` (:func:`in_grid_im`).

    The acceptance test repeats :func:`neural_ras.propagation.propagate`'s (the same call to the
    run's R-CLVF, so the same values), because the check runs just before it.
    """

    reason = Reason.GRID_STABILIZE

    def removals(self, stepper: RASStepper, states: Tensor, step: int) -> Tensor:
        """``(N,)`` bool: the states about to be accepted that the grid does not place in its ``I_M``."""
        if not _stabilizing(stepper, step):
            return torch.zeros(states.shape[0], dtype=torch.bool, device=states.device)
        finishing = stepper.values["rclvf"].value(states, 0.0) < stepper.im_level
        if not bool(finishing.any()):
            return finishing
        return finishing & ~in_grid_im(self.rclvf, states, self.im_level, self.settings).to(finishing.device)


def grid_checks(
    problem: Problem,
    grid_values: Mapping[str, GridValueFunction],
    settings: CertificationSettings | None = None,
    dtype: torch.dtype = torch.float64,
) -> list[GridReachCheck | GridAvoidCheck | GridFinishCheck | GridStabilizeCheck]:
    """The three checks for ``propagate(..., checks=..., im_level=settings.run_im_level)``, from the grid
    values of every ``problem.value_names()`` (``l*_grid`` computed here): reach, avoid, and the
    finish rule's (:class:`GridFinishCheck` or :class:`GridStabilizeCheck`), in that order."""
    settings = settings or CertificationSettings()
    missing = [name for name in problem.value_names() if name not in grid_values]
    if missing:
        raise ValueError(f"grid values {missing} are missing; got {sorted(grid_values)}, need {problem.value_names()}")
    for name in problem.value_names():
        if not isinstance(grid_values[name], GridValueFunction):
            raise ValueError(f"grid value {name!r} must be a GridValueFunction, got {type(grid_values[name]).__name__}")
    im_level = compute_im_level(problem, grid_values["rclvf"], settings.im_refine, dtype)
    finish = GridFinishCheck if settings.finish == "grid" else GridStabilizeCheck
    return [
        GridReachCheck(grid_values, settings),
        GridAvoidCheck(grid_values, settings),
        finish(grid_values["rclvf"], im_level, settings),
    ]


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
        out = asdict(self)
        out["settings"] = self.settings.to_dict()
        return out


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


def certify(
    problem: Problem,
    neural_values: Mapping[str, ValueFunction],
    grid_values: Mapping[str, GridValueFunction],
    states: Tensor,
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
    checks = grid_checks(problem, grid_values, certification)
    raw = propagate(
        problem, neural_values, states, settings, track=track, checks=checks, im_level=certification.run_im_level
    )
    codes = torch.tensor([int(r) for r in GRID_REASONS], device=raw.reasons.device)
    flagged = torch.isin(raw.reasons, codes)
    reasons, times = raw.reasons.clone(), raw.removal_times.clone()
    alone_possible = True
    if neural_result is None and certification.finish == "grid":
        try:
            neural_result = propagate(problem, neural_values, raw.states, settings)
        except EmptyIMError:  # the neural R-CLVF has no I_M of its own: the networks alone finish no state
            alone_possible = False
    if not alone_possible:
        neural_accepted = torch.zeros_like(raw.accepted)
        neural_im_level = None
        alone_accepted = alone_reasons = alone_times = None
    elif neural_result is not None:
        if neural_result.states.shape != raw.states.shape or not torch.equal(neural_result.states, raw.states):
            raise ValueError("neural_result was computed on other candidate states than the certified run")
        neural_accepted = neural_result.accepted.clone()
        alone_accepted = neural_result.accepted[flagged]
        alone_reasons, alone_times = neural_result.reasons[flagged], neural_result.removal_times[flagged]
        neural_im_level = neural_result.im_level
    else:
        neural_accepted = raw.accepted.clone()
        neural_im_level = raw.im_level
        alone_accepted = alone_reasons = alone_times = None
        if bool(flagged.any()):
            alone = propagate(problem, neural_values, raw.states[flagged], settings, im_level=raw.im_level)
            alone_accepted, alone_reasons, alone_times = alone.accepted, alone.reasons, alone.removal_times
            neural_accepted[flagged] = alone_accepted
    if alone_accepted is not None:
        reasons[flagged] = torch.where(alone_accepted, raw.reasons[flagged], alone_reasons)
        times[flagged] = torch.where(alone_accepted, raw.removal_times[flagged], alone_times)
    im_level = checks[-1].im_level if certification.finish == "grid" else raw.im_level
    result = dataclasses.replace(raw, reasons=reasons, removal_times=times, im_level=im_level)
    lost = flagged & neural_accepted
    raw_counts = raw.reason_counts()
    report = CertificationReport(
        candidates=int(result.accepted.numel()),
        neural_accepted=int(neural_accepted.sum()),
        certified=int(result.accepted.sum()),
        grid_removed=int(lost.sum()),
        grid_removed_reasons={r.name: int((reasons[lost] == int(r)).sum()) for r in GRID_REASONS},
        removed_otherwise=int((neural_accepted & ~result.accepted & ~flagged).sum()),
        gained=int((result.accepted & ~neural_accepted).sum()),
        grid_check_removals={r.name: raw_counts[r.name] for r in GRID_REASONS},
        grid_im_level=checks[-1].im_level,
        neural_im_level=neural_im_level,
        settings=certification,
    )
    if grid_result is not None:
        overlap = set_overlap(result.accepted, grid_result.accepted)
        report.grid_only_accepted = int(grid_result.accepted.sum())
        report.iou = float(overlap["iou"])
        report.only_certified = int(overlap["only_a"])
        report.only_grid = int(overlap["only_b"])
    return CertifiedRAS(result, neural_accepted, report, grid_result)


def certified_robustness(
    problem: Problem,
    neural_values: Mapping[str, ValueFunction],
    grid_values: Mapping[str, GridValueFunction],
    states: Tensor,
    settings: PropagationSettings | None = None,
    certification: CertificationSettings | None = None,
    seeds: Sequence[int] = range(5),
    policies: Sequence[str] = ("uniform", "bang_bang"),
) -> RobustnessReport:
    """:func:`neural_ras.robustness.check_robustness` for the certified procedure: re-run the neural
    ACSs with the grid checks and the finish rule on ``states`` ``(N, n)`` (normally the certified
    ones), per disturbance policy and seed (``disturbance_seed``; every other setting, the control
    seed included, stays ``settings``'). A state fails when a re-run does not accept it."""
    certification = certification or CertificationSettings()
    checks = grid_checks(problem, grid_values, certification)
    return check_robustness(
        problem, neural_values, states, settings, seeds, policies, certification.run_im_level, checks
    )


@dataclass
class RejectionTable:
    """Why Algorithm 1 with ``values`` removed some candidates, state by state (:func:`explain_rejections`).

    At the removal (forward time ``s``, step ``k = s / delta``) the step's half-spaces are rebuilt
    from ``values`` at the removal point ``x(s)`` and compared with the ``reference`` values
    (e.g. the grid) of the same name and value time. Rows are the explained states; every field
    is a tensor ``(N,)`` unless noted.

    Attributes:
        states: ``(N, n)`` the initial states.
        reasons: :class:`Reason` codes; removal_times: ``s``.
        points: ``(N, n)`` the removal points ``x(s)``.
        culprit: name of the half-space blamed (a list of N strings): for EMPTY_ACS the first one
            that is empty on its own, ``"intersection"`` when each alone leaves controls but
            together they leave none; ``"rclvf"`` for GRID_STABILIZE; ``""`` for other reasons.
        mode: a list of N strings: ``"above_band"`` (``V > band_upper * w``, or outside ``D_gamma``
            for the R-CLVF), ``"halfspace"`` (``V`` in the band, ``a . u <= b`` misses the control
            box), ``"intersection"``, ``"grid_check"`` (GRID_STABILIZE), ``"not_reproduced"`` (an
            EMPTY_ACS set that rounding in another batch leaves non-empty), or ``""``.
        value, reference_value: the culprit's ``V`` at ``x(s)`` from ``values`` and from ``reference``
            (NaN without a culprit; for ``"intersection"`` the first active half-space's).
        band_upper: ``band_upper * w``, the culprit's empty-above level (NaN for the R-CLVF).
        slack: ``b - min_{u in box} a . u`` of the culprit (``< 0``: the half-space misses the box).
        reference_slack: the same from the reference value at the same point and time.
        grad_error: ``|dV/dx - dV_ref/dx|`` (Euclidean) at ``x(s)``.
    """

    states: Tensor
    reasons: Tensor
    removal_times: Tensor
    points: Tensor
    culprit: list[str]
    mode: list[str]
    value: Tensor
    reference_value: Tensor
    band_upper: Tensor
    slack: Tensor
    reference_slack: Tensor
    grad_error: Tensor

    def rows(self) -> list[dict[str, Any]]:
        """One JSON-ready dict per state."""
        out = []
        for i in range(self.reasons.numel()):
            out.append({
                "state": self.states[i].tolist(),
                "reason": Reason(int(self.reasons[i])).name,
                "removal_time": float(self.removal_times[i]),
                "point": self.points[i].tolist(),
                "culprit": self.culprit[i],
                "mode": self.mode[i],
                **{k: float(getattr(self, k)[i]) for k in (
                    "value", "reference_value", "band_upper", "slack", "reference_slack", "grad_error")},
            })
        return out

    def summary(self) -> list[dict[str, Any]]:
        """Counts per ``(reason, culprit, mode)``, with the median removal time, ``V``, ``V_ref``,
        ``band_upper * w``, slacks and gradient error of each group, largest group first."""
        groups: dict[tuple[str, str, str], list[int]] = {}
        for i in range(self.reasons.numel()):
            key = (Reason(int(self.reasons[i])).name, self.culprit[i], self.mode[i])
            groups.setdefault(key, []).append(i)
        out = []
        for (reason, culprit, mode), rows in sorted(groups.items(), key=lambda kv: -len(kv[1])):
            idx = torch.tensor(rows)
            entry: dict[str, Any] = {"reason": reason, "culprit": culprit, "mode": mode, "count": len(rows)}
            for k in ("removal_times", "value", "reference_value", "band_upper", "slack", "reference_slack",
                      "grad_error"):
                column = getattr(self, k)[idx].double()
                column = column[torch.isfinite(column)]
                entry[f"median_{k}"] = float(column.median()) if column.numel() else math.nan
            out.append(entry)
        return out


def _min_over_box(a: Tensor, lo: Tensor, hi: Tensor) -> Tensor:
    """``min_{u in [lo, hi]} a . u``: ``(N, m)`` -> ``(N,)``."""
    return torch.minimum(a * lo, a * hi).sum(-1)


def explain_rejections(
    problem: Problem,
    values: Mapping[str, ValueFunction],
    reference: Mapping[str, ValueFunction],
    states: Tensor,
    settings: PropagationSettings | None = None,
    checks: Sequence[Any] = (),
    im_level: float | None = None,
) -> RejectionTable:
    """Re-run Algorithm 1 with ``values`` (and ``checks``, e.g. :func:`grid_checks`, with ``im_level =
    CertificationSettings.run_im_level``, to explain a certified run) on ``states`` ``(N, n)``,
    recording each trajectory, and explain every removal against ``reference`` (see :class:`RejectionTable`).

    The trajectories equal those of any batch holding these states (random streams are keyed by
    the initial state), so the states a larger run rejected can be explained on their own. Every
    trajectory is kept in memory (a few small tensors per state and step): explain a few thousand
    states, not a whole candidate grid.
    """
    settings = settings or PropagationSettings()
    states = torch.as_tensor(states, dtype=torch.float64)
    if states.ndim != 2 or states.shape[0] == 0:
        raise ValueError(f"explain_rejections needs a non-empty (N, n) array of states, got {tuple(states.shape)}")
    track = {str(i): states[i] for i in range(states.shape[0])}
    run = propagate(problem, values, states[:1], settings, track=track, checks=checks, im_level=im_level)
    stepper = RASStepper(problem, values, settings, run.im_level)
    ref_stepper = RASStepper(problem, reference, settings, run.im_level)
    trajectories = [run.trajectories[str(i)] for i in range(states.shape[0])]
    reasons = torch.tensor([int(tr.reason) for tr in trajectories])
    times = torch.tensor([tr.end_time for tr in trajectories], dtype=torch.float64)
    steps = torch.round(times / stepper.delta).long()
    points = torch.stack([tr.states[min(int(k), tr.states.shape[0] - 1)] for tr, k in zip(trajectories, steps)])
    n = states.shape[0]
    nan = torch.full((n,), math.nan, dtype=torch.float64)
    table = RejectionTable(states, reasons, times, points, [""] * n, [""] * n, nan.clone(), nan.clone(),
                           nan.clone(), nan.clone(), nan.clone(), nan.clone())
    empty = reasons == int(Reason.EMPTY_ACS)
    for k in sorted(set(steps[empty].tolist())):
        rows = ((steps == k) & empty).nonzero().flatten()
        _explain_step(stepper, ref_stepper, points[rows].to(stepper.dtype), int(k), rows, table)
    for row in (reasons == int(Reason.GRID_STABILIZE)).nonzero().flatten().tolist():
        x = points[row : row + 1].to(stepper.dtype)
        table.culprit[row], table.mode[row] = "rclvf", "grid_check"
        table.value[row] = float(values["rclvf"].value(x, 0.0)[0])
        table.reference_value[row] = float(reference["rclvf"].value(x, 0.0)[0])
    return table


def _explain_step(
    stepper: RASStepper, ref_stepper: RASStepper, x: Tensor, step: int, rows: Tensor, table: RejectionTable
) -> None:
    """Fill ``table`` at ``rows`` for the removal points ``x`` ``(R, n)`` of step ``step``."""
    halfspaces = stepper.constraints(x, step)
    reference = ref_stepper.constraints(x, step)
    lo, hi = stepper.u_lo, stepper.u_hi
    empty = stepper.admissible(halfspaces).empty
    alone = [intersect([h], lo, hi, stepper.settings.acs).empty for h in halfspaces]
    s = step * stepper.delta
    for r in range(x.shape[0]):
        if not bool(empty[r]):  # a borderline set flipped by batch-dependent rounding of the values
            table.mode[int(rows[r])] = "not_reproduced"
            continue
        pick = next((i for i, e in enumerate(alone) if bool(e[r])), None)
        row = int(rows[r])
        if pick is None:
            table.culprit[row], table.mode[row] = "intersection", "intersection"
            pick = next((i for i, h in enumerate(halfspaces) if bool(h.active[r])), 0)
        else:
            table.culprit[row] = halfspaces[pick].name
            table.mode[row] = "above_band" if bool(halfspaces[pick].empty[r]) else "halfspace"
        h, ref = halfspaces[pick], reference[pick]
        table.value[row] = float(h.values[r])
        table.reference_value[row] = float(ref.values[r])
        table.slack[row] = float(h.b[r] - _min_over_box(h.a[r : r + 1], lo, hi)[0])
        table.reference_slack[row] = float(ref.b[r] - _min_over_box(ref.a[r : r + 1], lo, hi)[0])
        t = stepper.value_time(h.name, s)
        grad, grad_t = stepper.values[h.name].gradients(x[r : r + 1], t)
        ref_grad = ref_stepper.values[h.name].gradients(x[r : r + 1], t)[0]
        table.grad_error[row] = float((grad - ref_grad.to(grad)).norm())
        if h.name != "rclvf":
            terms = dynamics_terms(stepper.dynamics, x[r : r + 1])
            width = step_change_bound(terms, grad.to(x), grad_t.to(x), stepper.delta)
            table.band_upper[row] = float(stepper.settings.acs.band_upper * width[0])
