"""Robustness of the RAS set: re-simulate accepted states under other disturbance realisations.

Algorithm 1 accepts a state after one closed-loop CSSP run with one realised disturbance (by
default the worst case of the active value). The ACS is robust by construction (each half-space
uses its own value's worst disturbance), so to first order in the step any disturbance in the box
keeps it admissible; sample-and-hold, grid error and the band are not first order. This module
re-runs Algorithm 1 on the accepted states, same controller and control seed, under many
``uniform`` random and ``bang_bang`` adversarial disturbance sequences, and counts who fails and why.
Without a disturbance input every re-run equals the original run, so nothing may fail.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import torch
from torch import Tensor

from neural_ras.certification.checks import grid_checks
from neural_ras.certification.settings import CertificationSettings
from neural_ras.grid.value_function import GridValueFunction
from neural_ras.io import json_ready
from neural_ras.problem import Problem
from neural_ras.propagation import PropagationSettings, RASStepper, Reason, StepCheck, propagate
from neural_ras.propagation.modes import resolve_mode
from neural_ras.value import ValueFunction


@dataclass
class RobustnessReport:
    """Outcome of the re-simulations.

    Attributes:
        states: ``(N, n)`` the re-simulated (accepted) states.
        runs: one entry per (policy, seed): ``failed`` count and ``reasons`` name -> count.
        failed_any: ``(N,)`` bool, failed in at least one run.
        settings: the base settings.
    """

    states: Tensor
    runs: list[dict[str, Any]] = field(default_factory=list)
    failed_any: Tensor | None = None
    settings: PropagationSettings | None = None

    def to_json(self) -> dict[str, Any]:
        """Per-run failures and reasons, the states failing any run, and the settings, JSON-ready."""
        failed = int(self.failed_any.sum()) if self.failed_any is not None else 0
        totals: dict[str, int] = {}
        for run in self.runs:
            for name, count in run["reasons"].items():
                totals[name] = totals.get(name, 0) + count
        return json_ready({
            "states": int(self.states.shape[0]),
            "runs": self.runs,
            "failed_in_any_run": failed,
            "failure_reasons_total": totals,
            "settings": self.settings.to_json() if self.settings else None,
        })


def robustness_reruns(
    problem: Problem,
    values: Mapping[str, ValueFunction],
    states: Tensor,
    *,
    settings: PropagationSettings | None = None,
    seeds: Sequence[int] = range(5),
    policies: Sequence[str] = ("uniform", "bang_bang"),
    im_level: float | None = None,
    checks: Sequence[StepCheck] = (),
    keys: Tensor | None = None,
    held_step_values: Mapping[str, GridValueFunction] | None = None,
) -> RobustnessReport:
    """Re-run Algorithm 1 on ``states`` (``(N, n)``, normally the accepted ones) per policy and seed.

    The control seed and every other setting stay those of ``settings``; only the realised
    disturbance (``policies``, each with ``disturbance_seed`` in ``seeds``) changes. ``im_level``
    (e.g. the original run's ``RASResult.im_level``) spares every re-run computing ``I_M`` again;
    None computes it once here for all of them. ``checks`` go to every re-run as to
    :func:`neural_ras.propagation.propagate` (the certified procedure re-runs its grid checks, see
    :func:`certified_robustness_reruns`). ``keys`` ``(N,)`` are the control streams of the accepted draws
    (``RASResult.draw_keys`` at ``RASResult.draw``; default the states' own, draw 0); every re-run is one
    draw per state.
    """
    settings = settings or PropagationSettings()
    states = torch.as_tensor(states)
    report = RobustnessReport(states=states, settings=settings)
    if states.shape[0] == 0:
        report.failed_any = torch.zeros(0, dtype=torch.bool)
        return report
    failed_any = torch.zeros(states.shape[0], dtype=torch.bool)
    if im_level is None:
        im_level = RASStepper(problem, values, settings, held_step_values=held_step_values).im_level
    for policy in policies:
        for seed in seeds:
            run_settings = dataclasses.replace(settings, disturbance=policy, disturbance_seed=int(seed), draws=1)
            result = propagate(problem, values, states, settings=run_settings, checks=checks, im_level=im_level,
                               keys=keys, held_step_values=held_step_values)
            failed = ~result.accepted.cpu()
            failed_any |= failed
            counts = {k: v for k, v in result.reason_counts().items() if v and k != Reason.ACCEPTED.name}
            report.runs.append({"policy": policy, "seed": int(seed), "failed": int(failed.sum()), "reasons": counts})
    report.failed_any = failed_any
    return report


def certified_robustness_reruns(
    problem: Problem,
    neural_values: Mapping[str, ValueFunction],
    grid_values: Mapping[str, GridValueFunction],
    states: Tensor,
    *,
    settings: PropagationSettings | None = None,
    certification: CertificationSettings | None = None,
    seeds: Sequence[int] = range(5),
    policies: Sequence[str] = ("uniform", "bang_bang"),
    keys: Tensor | None = None,
) -> RobustnessReport:
    """:func:`robustness_reruns` for the certified procedure: re-run the neural ACSs with the grid checks
    and the finish rule on ``states`` ``(N, n)`` (normally the certified ones), per disturbance policy
    and seed (``disturbance_seed``; every other setting, the control seed included, stays ``settings``').
    A state fails when a re-run does not accept it."""
    certification = certification or CertificationSettings()
    mode = resolve_mode((settings or PropagationSettings()).mode, problem)
    checks = grid_checks(problem, grid_values, certification, mode=mode)
    return robustness_reruns(
        problem, neural_values, states, settings=settings, seeds=seeds, policies=policies,
        im_level=certification.run_im_level, checks=checks, keys=keys, held_step_values=grid_values,
    )
