"""``neural-ras-ras``'s recipe: Algorithm 1 on a problem's candidates, with grid values or with
networks certified by the grid values; writes the RAS set, a report and a figure (:func:`run_ras`).

Reads the grid value functions ``<grid_dir>/<name>.npz`` written by ``neural-ras-grid`` (computing
and saving the missing ones with ``solver``), runs :func:`neural_ras.propagation.propagate` on the
candidates (default ``problem.candidate_grid()``) and writes, as one unit (:mod:`neural_ras.run_folder`:
the run holds ``output_dir``'s lock from its first output to its last, and its files are staged, then
moved into place with ``manifest.json``, the run's identity and each file's SHA-256 digest, last):

* ``ras.npz``: ``states (N, n)``, ``accepted (N,)`` bool, ``reason (N,)`` int, ``reason_names``,
  ``removal_time (N,)``, ``candidate_shape``, ``draw (N,)`` (each accepted state's certified control
  draw, -1 for the others), ``draw_key (N,)`` (its random-stream key) and ``run_id``;
* ``report.json``: mode, candidates, accepted, accepted_area (count x candidate cell volume),
  iterations, propagation_seconds, reasons (name -> count), settings, trajectories (outcome and reason
  of each named state, next to the paper's expectation), the falsification gate (robust mode) and the
  robustness re-runs when asked;
* ``controller.json``: what :meth:`neural_ras.controller.ACSController.from_ras_run` rebuilds the
  certified controller from (:mod:`neural_ras.controller_spec`);
* ``ras.png``: the paper-style figure;
* ``.hydra/{config,hydra,overrides}.yaml`` (the command line's composed config) and ``manifest.json``.

``report.json``, ``controller.json`` and ``ras.npz`` carry the run's identity (``run_id``), and every reader
checks them against the manifest and each other (:func:`neural_ras.controller_spec.load_run_files`). Every
input is checked before the lock is taken and before any value is solved: the settings, the gate
(``gate.adversaries=[]`` checks nothing and is refused), and the run's memory and steps
(:mod:`neural_ras.workflows.budgets`, against ``runtime.memory_limit``).

Robust mode (``ras.mode``: ``auto`` is robust for a problem with a disturbance input) reads the chained
values (:mod:`neural_ras.chaining`; missing ones are solved) and runs every accepted state through the
falsification gate (:mod:`neural_ras.certification.gate`, settings ``gate``).

``source=neural`` runs the same robust pipeline with trained chained values (``neural-ras-train
value=robust``: ``chain_i`` and ``finish`` chained to a grid file or to a trained run): the networks'
ACSs drive Algorithm 1, the grid's chained values check every step, and the gate re-runs the result.
``ras.mode=auto`` resolves to robust for it where the runs folder holds those runs, else to paper (with
a warning); on a problem with a disturbance input the certified set passes the gate in either mode.

``source=neural runs=<dir>``: the networks of ``<dir>/<name>/`` (one ``neural-ras-train`` run per
value name, as ``neural-ras-train value=paper`` or ``value=robust`` writes) drive Algorithm 1, every state is
cross-checked against the grid values (:func:`neural_ras.certification.certified_run`), and
report.json gains ``certification`` and ``neural_margin``; the robustness re-runs re-run the
certified procedure with the neural runs' settings.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from omegaconf import DictConfig
from torch import Tensor

from neural_ras.certification import (
    GateSettings,
    certified_robustness_reruns,
    robustness_reruns,
)
from neural_ras.certification.gate import adversary_suite, check_gate
from neural_ras.certification.runs import RASRun, gate_run, grid_run
from neural_ras.certification.settings import CertificationSettings, RobustnessSettings
from neural_ras.configs import section, to_plain
from neural_ras.controller_spec import ControllerSpec
from neural_ras.domain import Grid
from neural_ras.grid.storage import ValueStorage
from neural_ras.ground_truth import load_grid_values
from neural_ras.io import check_writable, save_npz_atomic, write_json_atomic
from neural_ras.neural.checkpoints import check_checkpoint_name
from neural_ras.neural.runs import load_neural_values
from neural_ras.problem import Problem
from neural_ras.propagation import PropagationSettings, RASResult, Reason
from neural_ras.propagation.modes import AUTO, Mode, PaperMode, RobustMode, resolve_mode
from neural_ras.run_folder import RunUnit, output_lock
from neural_ras.runtime import DEFAULT_RUNTIME, Runtime
from neural_ras.value import ValueFunction
from neural_ras.workflows.budgets import check_gate_budget, check_proof_budget, check_ras_budget
from neural_ras.workflows.common import RunOutputs, grid_overrides, instantiate_settings
from neural_ras.workflows.ras_neural import certified_from_config
from neural_ras.workflows.ras_sound import check_proven, proof_settings, write_sound_run

log = logging.getLogger("neural_ras.ras")
VALUE_SOURCES = ("grid", "neural")


def candidate_grid(problem: Problem, overrides: Mapping[str, Any]) -> Grid:
    """``problem.candidate_grid()`` with non-null ``lo``/``hi``/``shape`` overrides (errors name
    ``candidates.<key>``)."""
    base = problem.candidate_grid()
    spec = {"lo": base.lo, "hi": base.hi, "shape": base.shape, **overrides}
    return Grid.from_config(spec["lo"], spec["hi"], spec["shape"], base.periodic_dims, label="candidates")


def ras_report(problem: Problem, result: RASResult, candidates: Grid) -> dict[str, Any]:
    """The JSON report of a run (see the module docstring)."""
    report = result.to_json()
    report["problem"] = problem.name
    report["accepted_area"] = int(result.accepted.sum()) * candidates.cell_volume
    report["candidate_grid"] = {"lo": list(candidates.lo), "hi": list(candidates.hi), "shape": list(candidates.shape)}
    expected = {ns.name: ns.expected for ns in problem.named_states}
    for name, row in report["trajectories"].items():
        row["paper_expected"] = expected.get(name)
    return report


def _robustness(
    run: RASRun,
    states: Tensor,
    robustness: RobustnessSettings,
    certification: CertificationSettings,
) -> dict[str, Any]:
    """The robustness re-runs of the accepted states (each with its certified draw) under ``robustness``'
    disturbance policies and seeds: of the certified procedure (``source=neural``: the neural problem at the
    configured stabilize rate, the grid checks and finish rule) or of plain Algorithm 1 (``source=grid``)."""
    result = run.result
    seeds, policies = range(robustness.seeds), list(robustness.policies)
    accepted = states[result.accepted]
    keys = result.certified_keys()[result.accepted]
    if run.checks:
        report = certified_robustness_reruns(
            run.problem, run.values, run.grid_values, accepted, settings=result.settings, certification=certification,
            seeds=seeds, policies=policies, keys=keys,
        )
    else:
        report = robustness_reruns(
            run.problem, run.values, accepted, settings=result.settings, seeds=seeds, policies=policies,
            im_level=result.im_level, keys=keys,
        )
    return report.to_json()


def _write(
    cfg: DictConfig,
    unit: RunUnit,
    problem: Problem,
    result: RASResult,
    candidates: Grid,
    values: Mapping[str, ValueFunction],
    report: dict[str, Any],
) -> None:
    """``ras.npz``, ``report.json`` and (with ``cfg.plot``) ``ras.png`` into the run's ``unit``."""
    save_npz_atomic(
        unit.path("ras.npz"),
        states=result.states.numpy(),
        accepted=result.accepted.numpy(),
        reason=result.reasons.numpy(),
        reason_names=np.array([r.name for r in Reason]),
        removal_time=result.removal_times.numpy(),
        candidate_shape=np.array(candidates.shape),
        draw=torch.where(result.accepted, result.draw, torch.full_like(result.draw, -1)).numpy(),
        draw_key=result.certified_keys().numpy(),
        run_id=np.array(unit.run_id),
    )
    write_json_atomic(unit.path("report.json"), report)
    if cfg.plot:
        from neural_ras.plotting.figures import save_figure
        from neural_ras.plotting.ras import ras_figure

        save_figure(ras_figure(problem, result, candidates, values), unit.path("ras.png"))


def _spec(cfg: DictConfig, plan: RASPlan, run: RASRun, run_id: str) -> ControllerSpec:
    """The controller spec of a finished run (see :mod:`neural_ras.controller_spec`)."""
    neural, grid = cfg.source == "neural", plan.problem.grid
    return ControllerSpec(
        problem=to_plain(cfg.problem),
        grid={"lo": list(grid.lo), "hi": list(grid.hi), "shape": list(grid.shape)},
        mode=plan.mode.name,
        source=str(cfg.source),
        grid_dir=str(Path(cfg.grid_dir).resolve()),
        settings=run.result.settings.to_json(),
        im_level=float(run.result.im_level),
        hat_gamma=run.problem.hat_gamma if neural else None,
        runs=str(Path(cfg.runs).resolve()) if neural else None,
        checkpoint=str(cfg.checkpoint),
        storage=plan.storage.to_json(),
        run_id=run_id,
    )


def _neural_mode(settings: PropagationSettings, source: str, problem: Problem, runs: Any) -> PropagationSettings:
    """``settings`` for the value source: with ``source=neural``, ``ras.mode=auto`` on a disturbed problem is
    robust where the runs folder holds robust mode's trained values (``neural-ras-train value=robust``),
    else paper, with a warning that says what robust mode needs."""
    if source != "neural" or settings.mode != AUTO or problem.dynamics.disturbance_dim == 0:
        return settings
    robust = RobustMode(problem)
    names = robust.value_names()
    if runs is not None and all((Path(str(runs)) / name).is_dir() for name in names):
        return replace(settings, mode=robust.name)
    log.warning("source=neural: %s holds no trained robust values %s, so ras.mode=auto runs paper mode, which "
                "promises less under other disturbance signals (the gate still runs); train them with "
                "neural-ras-train problem=%s value=robust output_dir=<runs>", runs, names, problem.name)
    return replace(settings, mode=PaperMode.name)


@dataclass(frozen=True)
class RASPlan:
    """A RAS run's inputs, every one checked before the run holds its folder or solves anything."""

    problem: Problem
    settings: PropagationSettings
    mode: Mode
    candidates: Grid
    robustness: RobustnessSettings
    gate: GateSettings | None
    storage: ValueStorage


def plan_ras(cfg: DictConfig, runtime: Runtime) -> RASPlan:
    """Every input of the run checked, nothing solved or written: the source, problem, settings and mode, the
    candidates, the gate, the checkpoint name, and the run's memory and steps
    (:func:`~neural_ras.workflows.budgets.check_ras_budget`)."""
    source = cfg.source
    if source not in VALUE_SOURCES:
        raise ValueError(f"source={source!r} is not available; expected one of {list(VALUE_SOURCES)}")
    problem = Problem.from_config(cfg.problem, grid_overrides(cfg.grid, "grid"))
    settings: PropagationSettings = instantiate_settings(cfg.ras, "ras")
    settings = _neural_mode(settings, source, problem, cfg.runs)
    mode = resolve_mode(settings.mode, problem)
    settings = replace(settings, mode=mode.name)
    settings.checked_sampling(mode.sampling(settings.sampling))  # draws > 1 with a deterministic one fails here
    instantiate_settings(cfg.solver, "solver")
    candidates = candidate_grid(problem, grid_overrides(cfg.candidates, "candidates"))
    robustness = section(RobustnessSettings, "robustness", cfg.robustness)
    gate: GateSettings = instantiate_settings(cfg.gate, "gate")
    check_gate(gate, problem)
    check_checkpoint_name(cfg.checkpoint)
    storage = section(ValueStorage, "storage", cfg.storage)
    gated = mode.gated or (source == "neural" and problem.dynamics.disturbance_dim > 0)
    if mode.proves:
        if source != "grid":
            raise ValueError(f"ras.mode=sound proves grid values; source={source!r} is not one (use source=grid)")
        check_proof_budget(problem, mode.value_names(), candidates, proof_settings(cfg), runtime.memory_limit,
                           storage)
    else:
        check_ras_budget(problem, mode.value_names(), candidates, settings, mode, gate if gated else None,
                         runtime.memory_limit, storage)
    return RASPlan(problem, settings, mode, candidates, robustness, gate if gated else None, storage)


def run_ras(cfg: DictConfig, runtime: Runtime = DEFAULT_RUNTIME, outputs: RunOutputs | None = None) -> dict[str, Any]:
    """Run Algorithm 1 as configured, on ``runtime`` (its threads, the compile policy of any solve of a missing
    value, its memory limit); returns the report (also written to ``output_dir`` with ``outputs``' files,
    :class:`~neural_ras.workflows.common.RunOutputs`, whose ``on_start`` runs once the folder is held)."""
    with runtime.in_effect():
        return _run_ras(cfg, runtime, outputs or RunOutputs())


def _run_ras(cfg: DictConfig, runtime: Runtime, outputs: RunOutputs) -> dict[str, Any]:
    plan = plan_ras(cfg, runtime)
    problem, mode = plan.problem, plan.mode
    names = mode.value_names()
    neural = load_neural_values(problem, cfg.runs, cfg.checkpoint, names=names) if cfg.source == "neural" else None
    out = check_writable(cfg.output_dir, "output_dir")
    with output_lock(out, "neural-ras-ras"):
        outputs.start(out, write_files=False)
        solver = instantiate_settings(cfg.solver, "solver")
        grid_values = load_grid_values(problem, Path(cfg.grid_dir), names, solver, runtime, plan.storage)
        states = plan.candidates.states(dtype=torch.float64).reshape(-1, problem.dynamics.state_dim)
        log.info("%s: %s (%s mode) on %d candidates", problem.name, "the proof" if mode.proves else "Algorithm 1",
                 mode.name, states.shape[0])
        if mode.proves:
            with RunUnit(out) as unit:
                report = write_sound_run(cfg, plan, grid_values, states, unit, outputs.files)
            log.info("%s: %d of %d proven (%.2f s); run %s", problem.name, report["accepted"], report["candidates"],
                     report["propagation_seconds"], report["run_id"])
            check_proven(report)
            return report
        track = {ns.name: ns.state for ns in problem.named_states}
        if neural is None:
            run = grid_run(problem, grid_values, states, plan.settings, track, runtime, plan.storage.held_step_bytes)
        else:
            run = certified_from_config(cfg, problem, neural, grid_values, states, plan.settings, track)
        report = _finished(cfg, plan, run, states, runtime)
        report["storage"] = plan.storage.to_json()
        with RunUnit(out) as unit:
            report["run_id"] = unit.run_id
            _write(cfg, unit, problem, run.result, plan.candidates, run.values, report)
            _spec(cfg, plan, run, unit.run_id).save(unit.staging)
            for name, text in outputs.files.items():
                unit.path(name).write_text(text)
    log.info(
        "%s: %d of %d accepted in %d iterations (%.2f s); run %s",
        problem.name, report["accepted"], report["candidates"], report["iterations"], report["propagation_seconds"],
        report["run_id"],
    )
    return report


def _finished(cfg: DictConfig, plan: RASPlan, run: RASRun, states: Tensor, runtime: Runtime) -> dict[str, Any]:
    """The run through the gate (where it is gated) and the robustness re-runs; returns the report."""
    extra = {}
    if run.gated:
        gate = plan.gate or instantiate_settings(cfg.gate, "gate")
        suite = len(gate.adversaries) if gate.adversaries is not None else len(
            adversary_suite(run.problem, plan.mode.value_names()))
        check_gate_budget(run.problem, plan.mode.value_names(), run.result.settings, int(run.result.accepted.sum()),
                          suite, gate, runtime.memory_limit)
        gate_run(run, gate)
        extra = {"gate": run.gate.to_json(), "gate_settings": gate.to_json(), "certificate": run.certificate()}
    report = {**ras_report(plan.problem, run.result, plan.candidates), **run.extra, **extra}
    if plan.robustness.seeds > 0:
        certification = instantiate_settings(cfg.certification, "certification")
        report["robustness"] = _robustness(run, states, plan.robustness, certification)
    return report
