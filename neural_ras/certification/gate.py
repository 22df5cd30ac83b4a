"""Robust mode's falsification gate: every accepted state re-run under an adversary suite, and a
scenario bound on the failure probability of what is left.

Algorithm 1 accepts a state after one closed-loop run under one disturbance signal. The chained
values and held-step margins (:mod:`neural_ras.chaining`, :mod:`neural_ras.acs.held_step`) make every
other signal succeed too, up to the numerical error of the values; the gate checks it. Each accepted
(state, control draw) pair is re-run, with that draw's random stream and the run's own checks, under
every adversary of the suite (:func:`adversary_suite`): the worst case of each value, bang-bang and
uniform signals switching at every RK4 sub-step, each constant box corner, and the gradient adversary
(:mod:`neural_ras.propagation.disturbances`). A pair that fails any re-run is dropped; a state keeps
its next accepted draw that survives, and is removed with reason ``FALSIFIED`` when none does.

The scenario bound draws ``SCENARIO_OVERDRAW`` times ``scenario_runs`` independent pairs (an accepted
state, uniformly with replacement, and a disturbance signal of ``scenario_policy``, each pair with its
own random stream), re-runs them in the same batch as the adversaries and counts the failures ``k``
among the first ``N = scenario_runs`` pairs whose state survives the gate (fewer where the gate removes
over a fifth of the set). A pair drawn uniformly from the accepted set and kept when its state survives
is a pair drawn uniformly from the survivors, and neither the adversaries' verdicts nor the pairs'
order depend on the scenario's outcomes. Where a state survives with a later draw than its first, the
pairs are drawn again from the gated set and run after the gate. With confidence ``1 - beta`` the
probability that a random pair of that distribution fails is at most
``epsilon = BetaInv(1 - beta; k + 1, N - k)`` (the one-sided Clopper-Pearson bound; ``k = 0`` gives
``1 - beta^(1/N)``, about ``ln(1/beta) / N``). It is a statement about that signal distribution, which
the report names; the adversaries cover the signals a random draw rarely produces.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import torch
from scipy import stats
from torch import Tensor

from neural_ras.acs import HeldStepCache
from neural_ras.grid.value_function import GridValueFunction
from neural_ras.io import json_ready
from neural_ras.problem import Problem
from neural_ras.propagation import PropagationSettings, RASResult, Reason, StepCheck, check_policy, propagate
from neural_ras.propagation.streams import draw_keys
from neural_ras.validation import check_number
from neural_ras.value import ValueFunction

SCENARIO_OVERDRAW = 1.25
"""Scenario pairs drawn before the gate per pair of the bound (those on removed states are dropped; when
fewer than ``scenario_runs`` are left, the rest are drawn on the gated set and run after it)."""
SCENARIO_STREAM_SEED = 1_000_003
"""Offset of a top-up's pick generator seed from the gate's (stream 1 against the batch's stream 0)."""


@dataclass(frozen=True)
class GateSettings:
    """What the gate runs.

    Attributes:
        adversaries: the suite's disturbance policies; None: :func:`adversary_suite` of the problem.
        scenario_runs: ``N`` of the scenario bound (0: no bound; smaller where the gate removes over a
            fifth of the set, see the module docstring); ``ln(1/beta) / epsilon`` runs give ``epsilon``
            with no failure (13816 for ``epsilon = 1e-3`` at ``beta = 1e-6``).
        scenario_policy: the random signal of the scenario runs (a per-sub-step policy).
        beta: one minus the confidence of the bound.
        seed: seed of the scenario's state choice and signals.
    """

    adversaries: tuple[str, ...] | None = None
    scenario_runs: int = 14000
    scenario_policy: str = "bang_bang_substep"
    beta: float = 1e-6
    seed: int = 0

    def __post_init__(self) -> None:
        if self.adversaries is not None:
            object.__setattr__(self, "adversaries", tuple(check_policy(str(a)) for a in self.adversaries))
        check_number("GateSettings.scenario_runs", self.scenario_runs, minimum=0, integer=True)
        check_policy(self.scenario_policy)
        check_number("GateSettings.beta", self.beta, minimum=0, strict_minimum=True, maximum=0.5)
        check_number("GateSettings.seed", self.seed, integer=True)

    def to_json(self) -> dict[str, Any]:
        """The settings as a JSON-ready dict."""
        return json_ready(dataclasses.asdict(self))


def adversary_suite(problem: Problem, names: Sequence[str]) -> list[str]:
    """The default adversaries of a problem whose run reads the values ``names``: each windowed value's
    worst case, bang-bang and uniform signals per sub-step, the gradient adversary and every constant
    box corner; none without a disturbance input (every signal is the zero signal then)."""
    k = problem.dynamics.disturbance_dim
    if k == 0:
        return []
    windowed = [f"worst_of_{name}" for name in names if problem.value_window(name) is not None]
    return [*windowed, "bang_bang_substep", "uniform_substep", "gradient", *(f"corner_{c}" for c in range(2**k))]


def check_gate(gate: GateSettings, problem: Problem) -> None:
    """A ValueError when ``gate.adversaries`` is an empty list on a problem with a disturbance input: a gate
    that re-runs nothing checks nothing, and a certificate must never list it as passed."""
    if gate.adversaries is not None and not gate.adversaries and problem.dynamics.disturbance_dim > 0:
        raise ValueError("gate.adversaries=[] re-runs the accepted set under no adversary, so the gate would check "
                         "nothing; leave gate.adversaries null (the suite of the problem: "
                         f"{adversary_suite(problem, [])}, and each windowed value's worst case) or name some")


def clopper_pearson_upper(failures: int, runs: int, beta: float) -> float:
    """The one-sided ``1 - beta`` upper confidence bound of a failure probability from ``failures`` of ``runs``."""
    if runs == 0:
        return 1.0
    if failures >= runs:
        return 1.0
    return float(stats.beta.ppf(1.0 - beta, failures + 1, runs - failures))


@dataclass
class ScenarioBound:
    """``runs`` independent (state, signal) pairs of ``policy``, ``failures`` of them failed: the failure
    probability is at most ``epsilon`` with confidence ``confidence``."""

    runs: int
    failures: int
    epsilon: float
    confidence: float
    policy: str


@dataclass
class GateReport:
    """What the gate did: the ``adversaries`` run, per adversary the pairs it falsified
    (``falsified_pairs``), the states removed as FALSIFIED, the rounds (a round re-runs each state's next
    accepted draw), the scenario bound and the re-run seconds."""

    adversaries: list[str]
    falsified_pairs: dict[str, int] = field(default_factory=dict)
    falsified_states: int = 0
    rounds: int = 0
    pairs_checked: int = 0
    scenario: ScenarioBound | None = None
    seconds: float = 0.0

    def to_json(self) -> dict[str, Any]:
        """The report as a JSON-ready dict."""
        return json_ready(dataclasses.asdict(self))


def _rerun(
    problem: Problem,
    values: Mapping[str, ValueFunction],
    states: Tensor,
    keys: Tensor,
    settings: PropagationSettings,
    context: dict[str, Any],
    disturbance_keys: Tensor | None = None,
    disturbances: Sequence[str] | None = None,
) -> RASResult:
    """One re-run of ``states`` with control ``keys`` under ``settings`` (one draw each), each row under
    its own disturbance policy where ``disturbances`` names them."""
    return propagate(problem, values, states, settings=dataclasses.replace(settings, draws=1), keys=keys,
                     disturbance_keys=disturbance_keys, disturbances=disturbances, **context)


def _scenario_pairs(
    result: RASResult, gate: GateSettings, count: int, stream: int = 0
) -> tuple[Tensor, Tensor] | None:
    """``(pick, signal)``: ``count`` candidates drawn uniformly with replacement from ``result``'s
    accepted set, and each pair's own disturbance key (None without runs or states). ``stream`` 0 gives
    the pairs that ride the gate's batch, 1 a top-up independent of them (its own picks and signals)."""
    accepted = result.accepted.nonzero().flatten().cpu()
    if count == 0 or accepted.numel() == 0:
        return None
    gen = torch.Generator().manual_seed(gate.seed + stream * SCENARIO_STREAM_SEED)
    pick = accepted[torch.randint(accepted.numel(), (count,), generator=gen)]
    return pick, draw_keys(torch.arange(count, dtype=torch.int64) + (gate.seed << 32) + (stream << 31), 1)


@dataclass
class _ScenarioRows:
    """The scenario pairs riding the gate's first batch: ``states`` ``(S, n)``, their control ``keys`` and
    signal keys ``signals`` ``(S,)``, all under ``policy``."""

    states: Tensor
    keys: Tensor
    signals: Tensor
    policy: str


def _survivors(
    problem: Problem,
    values: Mapping[str, ValueFunction],
    states: Tensor,
    keys: Tensor,
    settings: PropagationSettings,
    adversaries: Sequence[str],
    context: dict[str, Any],
    report: GateReport,
    scenario: _ScenarioRows | None = None,
) -> tuple[Tensor, Tensor | None]:
    """``(alive, scenario_ok)``: ``(P,)`` bool, the pairs ``(states, keys)`` accepted under every adversary,
    and ``(S,)`` bool, the ``scenario`` pairs accepted under their signals (None without them); every
    re-run in one batch (each row's run is the one its policy alone gives it)."""
    count = states.shape[0]
    rows_states, rows_keys = [states.repeat(len(adversaries), 1)], [keys.repeat(len(adversaries))]
    rows_signals = [keys.repeat(len(adversaries))]
    policies = [adversary for adversary in adversaries for _ in range(count)]
    if scenario is not None:
        rows_states.append(scenario.states)
        rows_keys.append(scenario.keys)
        rows_signals.append(scenario.signals)
        policies += [scenario.policy] * scenario.states.shape[0]
    run = _rerun(problem, values, torch.cat(rows_states), torch.cat(rows_keys), settings, context,
                 disturbance_keys=torch.cat(rows_signals), disturbances=policies)
    accepted = run.accepted.cpu()
    failed = ~accepted[: len(adversaries) * count].reshape(len(adversaries), count)
    for adversary, row in zip(adversaries, failed):
        report.falsified_pairs[adversary] = report.falsified_pairs.get(adversary, 0) + int(row.sum())
    return ~failed.any(0), None if scenario is None else accepted[len(adversaries) * count:]


def _bound(failures: int, runs: int, gate: GateSettings) -> ScenarioBound:
    return ScenarioBound(runs, failures, clopper_pearson_upper(failures, runs, gate.beta), 1.0 - gate.beta,
                         gate.scenario_policy)


def _scenario_failures(
    problem: Problem,
    values: Mapping[str, ValueFunction],
    result: RASResult,
    settings: PropagationSettings,
    gate: GateSettings,
    context: dict[str, Any],
    count: int,
    stream: int,
) -> tuple[int, int]:
    """``(failures, runs)`` of ``count`` scenario pairs on ``result``'s accepted states with their draws
    (:func:`_scenario_pairs` stream ``stream``), in a run of their own; ``(0, 0)`` without states."""
    pairs = _scenario_pairs(result, gate, count, stream)
    if pairs is None:
        return 0, 0
    pick, signal = pairs
    scenario_settings = dataclasses.replace(settings, disturbance=gate.scenario_policy)
    run = _rerun(problem, values, result.states[pick], result.certified_keys()[pick], scenario_settings, context,
                 disturbance_keys=signal)
    return int((~run.accepted).sum()), count


def falsification_gate(
    problem: Problem,
    values: Mapping[str, ValueFunction],
    result: RASResult,
    *,
    gate: GateSettings | None = None,
    checks: Sequence[StepCheck] = (),
    held_step_values: Mapping[str, GridValueFunction] | None = None,
    im_level: float | None = None,
    held_step_cache: HeldStepCache | None = None,
) -> tuple[RASResult, GateReport]:
    """Re-run ``result``'s accepted (state, draw) pairs under the adversary suite (see the module
    docstring) with ``result.settings``, the same ``checks`` and ``I_M`` level (``im_level``, default
    ``result.im_level``: a certified run passes the level its loop ran with); returns the gated result
    (FALSIFIED states removed, each accepted state's ``draw`` the one that survived) and the report.
    The re-runs share ``held_step_cache`` (a new one if None; pass the run's own to reuse its frames)."""
    gate = gate or GateSettings()
    check_gate(gate, problem)
    settings = result.settings
    start = time.perf_counter()
    names = result.mode.value_names()
    suite = list(gate.adversaries) if gate.adversaries is not None else adversary_suite(problem, names)
    report = GateReport(adversaries=suite)
    context = {"checks": checks, "im_level": result.im_level if im_level is None else im_level,
               "held_step_values": held_step_values, "held_step_cache": held_step_cache or HeldStepCache()}
    overdrawn = math.ceil(SCENARIO_OVERDRAW * gate.scenario_runs)
    pairs = _scenario_pairs(result, gate, overdrawn) if problem.dynamics.disturbance_dim > 0 else None
    scenario = None if pairs is None else _ScenarioRows(
        result.states[pairs[0]], result.certified_keys()[pairs[0]], pairs[1], gate.scenario_policy)
    scenario_ok = None
    open_draws = result.draw_accepted.clone().cpu()
    survived = torch.full_like(result.draw.cpu(), -1)
    pending = open_draws.any(-1)
    while bool(pending.any()) and suite:
        rows = pending.nonzero().flatten()
        draw = open_draws[rows].to(torch.int64).argmax(-1)
        keys = result.draw_keys[rows, draw].cpu()
        alive, ok = _survivors(problem, values, result.states[rows], keys, settings, suite, context, report, scenario)
        if scenario is not None:  # the scenario pairs ride the first round only
            scenario_ok, scenario = ok, None
        report.rounds += 1
        report.pairs_checked += int(rows.numel())
        survived[rows[alive]] = draw[alive]
        open_draws[rows, draw] = False
        pending[rows[alive]] = False
        pending &= open_draws.any(-1)
    if not suite:
        survived = result.draw.cpu().clone()
    accepted = survived >= 0
    falsified = result.accepted.cpu() & ~accepted
    reasons = torch.where(falsified, torch.full_like(result.reasons, int(Reason.FALSIFIED)), result.reasons.cpu())
    report.falsified_states = int(falsified.sum())
    gated = dataclasses.replace(result, accepted=accepted, reasons=reasons, draw=survived)
    first_draws = bool((survived[accepted] == result.draw.cpu()[accepted]).all())
    failures, runs = 0, 0
    if scenario_ok is not None and first_draws:
        kept = accepted[pairs[0]]
        kept &= kept.cumsum(0) <= gate.scenario_runs  # the first scenario_runs pairs on surviving states
        failures, runs = int((kept & ~scenario_ok).sum()), int(kept.sum())
    if problem.dynamics.disturbance_dim > 0 and runs < gate.scenario_runs:
        # the gate changed draws, or removed more states than the overdraw covers: the rest on the gated set
        more = _scenario_failures(problem, values, gated, settings, gate, context, gate.scenario_runs - runs,
                                  stream=1 if runs else 0)
        failures, runs = failures + more[0], runs + more[1]
    if runs:
        report.scenario = _bound(failures, runs, gate)
    report.seconds = time.perf_counter() - start
    return gated, report

