"""Why a run removed the states it removed: each re-run alone with its trajectory recorded and its
removal explained against reference values (:func:`explain_rejections`, :class:`RejectionTable`)."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

from neural_ras.acs import dynamics_terms, intersect, step_change_bound
from neural_ras.io import json_ready
from neural_ras.problem import Problem
from neural_ras.propagation import PropagationSettings, RASStepper, Reason, StepCheck, propagate
from neural_ras.value import ValueFunction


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
        """One JSON-ready dict per state (NaN entries as None)."""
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
        return json_ready(out)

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
        return json_ready(out)


def _min_over_box(a: Tensor, lo: Tensor, hi: Tensor) -> Tensor:
    """``min_{u in [lo, hi]} a . u``: ``(N, m)`` -> ``(N,)``."""
    return torch.minimum(a * lo, a * hi).sum(-1)


def explain_rejections(
    problem: Problem,
    values: Mapping[str, ValueFunction],
    reference: Mapping[str, ValueFunction],
    states: Tensor,
    *,
    settings: PropagationSettings | None = None,
    checks: Sequence[StepCheck] = (),
    im_level: float | None = None,
) -> RejectionTable:
    """Re-run Algorithm 1 with ``values`` (and ``checks``, e.g.
    :func:`~neural_ras.certification.checks.grid_checks`, with ``im_level =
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
    run = propagate(problem, values, states[:1], settings=settings, track=track, checks=checks, im_level=im_level)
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
        t = stepper.problem.value_time(h.name, s)
        grad, grad_t = stepper.values[h.name].gradients(x[r : r + 1], t)
        ref_grad = ref_stepper.values[h.name].gradients(x[r : r + 1], t)[0]
        table.grad_error[row] = float((grad - ref_grad.to(grad)).norm())
        if h.name != "rclvf":
            terms = dynamics_terms(stepper.dynamics, x[r : r + 1])
            width = step_change_bound(terms, grad.to(x), grad_t.to(x), stepper.delta)
            table.band_upper[row] = float(stepper.settings.acs.band_upper * width[0])
