"""A RAS run as one object (:class:`RASRun`): Algorithm 1 on grid values (:func:`grid_run`) or the networks'
certified run (:func:`neural_run`), then the falsification gate where the run's mode or a disturbance input
asks for it (:func:`gate_run`), and the certificate that says what every accepted state passed
(:func:`certificate`). ``neural-ras-ras`` and the Python front door (:mod:`neural_ras.api`) run the same steps.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from torch import Tensor

from neural_ras.acs import HeldStepCache
from neural_ras.acs.held_step import STORE_BYTES
from neural_ras.certification.checks import grid_checks
from neural_ras.certification.gate import GateReport, GateSettings, falsification_gate
from neural_ras.certification.neural_runs import certified_run, margin_of, neural_problem
from neural_ras.certification.settings import CertificationSettings, NeuralRunSettings
from neural_ras.domain import Grid
from neural_ras.grid.value_function import GridValueFunction
from neural_ras.problem import Problem
from neural_ras.propagation import PropagationSettings, RASResult, StepCheck, propagate
from neural_ras.runtime import DEFAULT_RUNTIME, Runtime
from neural_ras.value import ValueFunction


@dataclass
class RASRun:
    """A RAS run and how to repeat it.

    Attributes:
        result: the accepted set (of a certified run the certified set, ``settings`` the neural runs'; of a
            gated run the gated one).
        values: the value functions whose ACSs drove it (grid values or networks).
        grid_values: the grid values (the ground truth and the held-step margins; the same as ``values`` for
            a grid run).
        problem: the problem its ACSs used (a certified run's with the neural stabilize rate applied).
        checks: its grid checks (none for a grid run).
        im_level: the ``I_M`` level its loop ran with (None: the result's).
        extra: report fields of a certified run (``source``, ``certification``, ``neural_margin``, ...).
        gate: the gate's report, once gated.
        gate_settings: what the gate ran with.
        held_step_cache: the held-step bounds its runs share.
        candidates: the grid its candidate states came from (None: states given one by one).
        grid_result: a certified run's grid-only Algorithm 1 on the same candidates (for the overlap).
    """

    result: RASResult
    values: Mapping[str, ValueFunction]
    grid_values: Mapping[str, GridValueFunction]
    problem: Problem
    checks: list[StepCheck] = field(default_factory=list)
    im_level: float | None = None
    extra: dict[str, Any] = field(default_factory=dict)
    gate: GateReport | None = None
    gate_settings: GateSettings | None = None
    held_step_cache: HeldStepCache = field(default_factory=HeldStepCache)
    candidates: Grid | None = None
    grid_result: RASResult | None = None

    @property
    def neural(self) -> bool:
        """Whether networks drove the run (certified by the grid values)."""
        return bool(self.checks)

    @property
    def gated(self) -> bool:
        """Whether the run is to be gated: its mode's rule, or a certified run on a problem with a disturbance
        input (the networks' ACSs are checked under one signal only)."""
        return self.result.mode.gated or (self.neural and self.problem.dynamics.disturbance_dim > 0)

    def certificate(self) -> dict[str, Any] | None:
        """What every accepted state passed, once gated (:func:`certificate`)."""
        return None if self.gate is None else certificate(self, self.gate)


def grid_run(
    problem: Problem,
    values: Mapping[str, GridValueFunction],
    states: Tensor,
    settings: PropagationSettings,
    track: Mapping[str, Sequence[float] | Tensor] | None = None,
    runtime: Runtime = DEFAULT_RUNTIME,
    held_step_bytes: int = STORE_BYTES,
) -> RASRun:
    """Algorithm 1 on ``states`` ``(N, n)`` with the grid ``values`` (the mode's), ``track`` recorded; the
    held-step bounds compile as ``runtime`` says and keep ``held_step_bytes`` of pooled frames for the gate."""
    cache = HeldStepCache(held_step_bytes, runtime=runtime)
    result = propagate(problem, values, states, settings=settings, track=track, held_step_cache=cache)
    return RASRun(result, values, values, problem, held_step_cache=cache)


def neural_run(
    problem: Problem,
    neural_values: Mapping[str, ValueFunction],
    grid_values: Mapping[str, GridValueFunction],
    states: Tensor,
    settings: PropagationSettings,
    *,
    certification: CertificationSettings | None = None,
    options: NeuralRunSettings | None = None,
    compare_grid: bool = True,
    track: Mapping[str, Sequence[float] | Tensor] | None = None,
) -> RASRun:
    """The networks' certified run (:func:`~neural_ras.certification.neural_runs.certified_run`: their ACSs,
    every state cross-checked against ``grid_values``), driven as ``options`` say (sampling buffer,
    stabilize rate); ``extra`` holds the report's ``certification``, ``neural_margin`` and
    ``neural_stabilize_rate``."""
    certification = certification or CertificationSettings()
    options = options or NeuralRunSettings()
    margin = margin_of(problem, neural_values, grid_values, settings, options)
    rate = options.stabilize_rate
    out = certified_run(
        problem, neural_values, grid_values, states, settings=settings, certification=certification,
        compare_grid=compare_grid, track=track, margin=margin, stabilize_rate=rate,
    )
    extra = {"source": "neural", "certification": out.report.to_json(),
             "neural_margin": margin.to_json() if margin is not None else None, "neural_stabilize_rate": rate}
    checks = grid_checks(problem, grid_values, certification, mode=out.result.mode)
    return RASRun(out.result, neural_values, grid_values, neural_problem(problem, rate), checks,
                  certification.run_im_level, extra, grid_result=out.grid_result)


def gate_run(run: RASRun, gate: GateSettings | None = None) -> RASRun:
    """``run`` through the falsification gate (:func:`~neural_ras.certification.gate.falsification_gate`, with the
    run's checks, ``I_M`` level and held-step bounds): its result becomes the gated one, ``gate`` its report."""
    gate = gate or GateSettings()
    run.result, run.gate = falsification_gate(
        run.problem, run.values, run.result, gate=gate, checks=run.checks, held_step_values=run.grid_values,
        im_level=run.im_level, held_step_cache=run.held_step_cache,
    )
    run.gate_settings = gate
    return run


def certificate(run: RASRun, report: GateReport) -> dict[str, Any]:
    """The checks every accepted state of a gated run passed (a check that ran on nothing is listed under
    ``not_checked``, never under ``passed``), and the scenario bound."""
    settings, mode = run.result.settings, run.result.mode
    passed = [mode.guarantee]
    if run.neural:
        passed.append("the networks' ACSs checked at every step against the grid values of the same names "
                      "(GRID_REACH, GRID_AVOID), finished only in the grid's I_M")
    if mode.held_step_margins(settings.acs):
        passed.append("held-step margins from the grid values on every half-space" if run.neural
                      else "held-step margins on every grid half-space")
    not_checked = []
    if report.adversaries:
        passed.append(f"no failure under any of the {len(report.adversaries)} adversaries {report.adversaries}")
    else:
        not_checked.append("no adversary re-ran the set (the problem has no disturbance input: the one signal is "
                           "the zero signal the run itself checked)" if run.problem.dynamics.disturbance_dim == 0
                           else "no adversary re-ran the set")
    scenario = report.scenario
    if scenario is None:
        not_checked.append("no scenario bound (no scenario runs)")
    return {
        "passed": passed,
        "not_checked": not_checked,
        "scenario": None if scenario is None else (
            f"{scenario.failures} failures in {scenario.runs} random ({scenario.policy}) runs: failure probability "
            f"<= {scenario.epsilon:.3g} with confidence {scenario.confidence}"),
        "assumes": "the grid values' numerical error stays inside their margins (chain_margin_cells, the "
                   "held-step bound); the values are a grid's, not exact",
    }
