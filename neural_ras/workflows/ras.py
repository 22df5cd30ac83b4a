"""``neural-ras-ras``'s recipe: Algorithm 1 on a problem's candidates, with grid values or with
networks certified by the grid values; writes the RAS set, a report and a figure (:func:`run_ras`).

Reads the grid value functions ``<grid_dir>/<name>.npz`` written by ``neural-ras-grid`` (computing
and saving the missing ones with ``solver``), runs :func:`neural_ras.propagation.propagate` on the
candidates (default ``problem.candidate_grid()``) and writes, each through a temporary file:

* ``ras.npz``: ``states (N, n)``, ``accepted (N,)`` bool, ``reason (N,)`` int, ``reason_names``,
  ``removal_time (N,)``, ``candidate_shape``;
* ``report.json``: candidates, accepted, accepted_area (count x candidate cell volume), iterations,
  propagation_seconds, reasons (name -> count), settings, trajectories (outcome and reason of
  each named state, next to the paper's expectation), and the robustness re-runs when asked;
* ``ras.png``: the paper-style figure.

``values=neural runs=<dir>``: the networks of ``<dir>/<name>/`` (one ``neural-ras-train`` run per
value name, as ``neural-ras-train value=all`` writes) drive Algorithm 1, every state is
cross-checked against the grid values (:func:`neural_ras.certification.certified_run`), and
report.json gains ``certification`` and ``neural_margin``; the robustness re-runs re-run the
certified procedure with the neural runs' settings.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from omegaconf import DictConfig
from torch import Tensor

from neural_ras.certification import (
    CertificationSettings,
    NeuralMargin,
    certified_robustness,
    certified_run,
    check_robustness,
    neural_margin,
    neural_problem,
)
from neural_ras.configs import to_plain
from neural_ras.domain import Grid
from neural_ras.grid.value_function import GridValueFunction
from neural_ras.ground_truth import load_grid_values
from neural_ras.io import check_writable, save_npz_atomic, write_json_atomic
from neural_ras.neural.checkpoints import check_checkpoint_name
from neural_ras.neural.runs import load_neural_values
from neural_ras.neural.value_function import NeuralValueFunction
from neural_ras.problem import Problem
from neural_ras.propagation import PropagationSettings, RASResult, Reason, propagate
from neural_ras.propagation.settings import DISTURBANCE_POLICIES
from neural_ras.validation import check_number
from neural_ras.value import ValueFunction
from neural_ras.workflows.common import grid_overrides, instantiate_settings

log = logging.getLogger("neural_ras.ras")
VALUE_SOURCES = ("grid", "neural")


def candidate_grid(problem: Problem, overrides: Mapping[str, Any]) -> Grid:
    """``problem.candidate_grid()`` with non-null ``lo``/``hi``/``shape`` overrides (errors name
    ``candidates.<key>``)."""
    base = problem.candidate_grid()
    spec = {"lo": base.lo, "hi": base.hi, "shape": base.shape, **overrides}
    return Grid.from_config(spec["lo"], spec["hi"], spec["shape"], base.periodic_dims, label="candidates")


def check_robustness_options(cfg: Mapping[str, Any]) -> None:
    """``robustness.seeds`` (an integer >= 0) and ``robustness.policies`` (disturbance policy names),
    checked before Algorithm 1 runs."""
    check_number("robustness.seeds", cfg.get("seeds"), minimum=0, integer=True)
    policies = to_plain(cfg.get("policies"))
    if not isinstance(policies, list) or any(p not in DISTURBANCE_POLICIES for p in policies):
        raise ValueError(f"robustness.policies must be a list of {list(DISTURBANCE_POLICIES)}, got {policies!r}")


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


def stabilize_rate_from_config(cfg: Mapping[str, Any]) -> float:
    """``cfg.neural_stabilize_rate`` (null or absent = 1, the problem's ``hat_gamma``)."""
    rate = check_number("neural_stabilize_rate", cfg.get("neural_stabilize_rate"), minimum=0, allow_none=True)
    return 1.0 if rate is None else float(rate)


def neural_options_from_config(
    cfg: Mapping[str, Any],
    problem: Problem,
    neural_values: Mapping[str, NeuralValueFunction],
    grid_values: Mapping[str, GridValueFunction],
    settings: PropagationSettings,
) -> tuple[NeuralMargin | None, float]:
    """The neural runs' sampling buffer and stabilize rate of a ``ras`` config (``cfg.neural_margin``:
    ``factor`` null = no buffer; ``cfg.neural_stabilize_rate``, null = 1). A config composed from
    ``ras.yaml`` gives the CLI's defaults, which the notebooks use."""
    margin_cfg = dict(to_plain(cfg.get("neural_margin")) or {})
    unknown = sorted(set(margin_cfg) - {"factor", "band"})
    if unknown:
        raise ValueError(f"unknown neural_margin settings {unknown}; expected some of ['band', 'factor']")
    margin = None
    if check_number("neural_margin.factor", margin_cfg.get("factor"), minimum=0, allow_none=True) is not None:
        band = check_number("neural_margin.band", margin_cfg.get("band", 0.1), minimum=0, strict_minimum=True)
        margin = neural_margin(problem, neural_values, grid_values, settings, factor=float(margin_cfg["factor"]),
                               band=float(band))
    return margin, stabilize_rate_from_config(cfg)


def certified_from_config(
    cfg: DictConfig,
    problem: Problem,
    neural_values: Mapping[str, NeuralValueFunction],
    grid_values: Mapping[str, GridValueFunction],
    states: Tensor,
    settings: PropagationSettings,
    track: Mapping[str, Sequence[float] | Tensor] | None = None,
) -> tuple[RASResult, dict[str, Any]]:
    """``neural-ras-ras values=neural``: the certified run as configured (``cfg.certification``,
    ``cfg.compare_grid``, ``cfg.neural_margin``, ``cfg.neural_stabilize_rate``); returns the certified
    :class:`RASResult` (its ``settings`` are the neural runs') and the report's extra fields
    (``certification``: the :class:`~neural_ras.certification.CertificationReport`, ``neural_margin``,
    ``neural_stabilize_rate``)."""
    certification: CertificationSettings = instantiate_settings(cfg.certification, "certification")
    margin, rate = neural_options_from_config(cfg, problem, neural_values, grid_values, settings)
    out = certified_run(
        problem, neural_values, grid_values, states, settings=settings, certification=certification,
        compare_grid=bool(cfg.compare_grid), track=track, margin=margin, stabilize_rate=rate,
    )
    extra = {"values": "neural", "runs": str(cfg.runs), "certification": out.report.to_json(),
             "neural_margin": margin.to_json() if margin is not None else None, "neural_stabilize_rate": rate}
    return out.result, extra


def _robustness(
    cfg: DictConfig,
    problem: Problem,
    values: Mapping[str, ValueFunction],
    grid_values: Mapping[str, GridValueFunction],
    states: Tensor,
    result: RASResult,
) -> dict[str, Any]:
    """The robustness re-runs of the accepted states under ``cfg.robustness``' disturbance policies and
    seeds: of the certified procedure (``values=neural``: the neural problem at the configured stabilize
    rate, the grid checks and finish rule) or of plain Algorithm 1 (``values=grid``)."""
    seeds, policies = range(int(cfg.robustness.seeds)), list(cfg.robustness.policies)
    accepted = states[result.accepted]
    if cfg["values"] == "neural":
        report = certified_robustness(
            neural_problem(problem, stabilize_rate_from_config(cfg)), values, grid_values, accepted,
            settings=result.settings, certification=instantiate_settings(cfg.certification, "certification"),
            seeds=seeds, policies=policies,
        )
    else:
        report = check_robustness(
            problem, values, accepted, settings=result.settings, seeds=seeds, policies=policies,
            im_level=result.im_level,
        )
    return report.to_json()


def _write(
    cfg: DictConfig,
    out: Path,
    problem: Problem,
    result: RASResult,
    states: Tensor,
    candidates: Grid,
    values: Mapping[str, ValueFunction],
    report: dict[str, Any],
) -> None:
    """``ras.npz``, ``report.json`` and (with ``cfg.plot``) ``ras.png`` in ``out``."""
    save_npz_atomic(
        out / "ras.npz",
        states=states.numpy(),
        accepted=result.accepted.numpy(),
        reason=result.reasons.numpy(),
        reason_names=np.array([r.name for r in Reason]),
        removal_time=result.removal_times.numpy(),
        candidate_shape=np.array(candidates.shape),
    )
    write_json_atomic(out / "report.json", report)
    if cfg.plot:
        from neural_ras.plotting.figures import save_figure
        from neural_ras.plotting.ras import ras_figure

        save_figure(ras_figure(problem, result, candidates, values), out / "ras.png")


def run_ras(cfg: DictConfig) -> dict[str, Any]:
    """Run Algorithm 1 as configured; returns the report (also written to ``output_dir``)."""
    source = cfg["values"]
    if source not in VALUE_SOURCES:
        raise ValueError(f"values={source!r} is not available; expected one of {list(VALUE_SOURCES)}")
    problem = Problem.from_config(cfg.problem, grid_overrides(cfg.grid, "grid"))
    settings: PropagationSettings = instantiate_settings(cfg.ras, "ras")
    solver = instantiate_settings(cfg.solver, "solver")
    candidates = candidate_grid(problem, grid_overrides(cfg.candidates, "candidates"))
    check_robustness_options(cfg.robustness)
    check_checkpoint_name(cfg.checkpoint)
    neural = load_neural_values(problem, cfg.runs, cfg.checkpoint) if source == "neural" else None
    out = check_writable(cfg.output_dir, "output_dir")
    grid_values = load_grid_values(problem, Path(cfg.grid_dir), solver)
    states = candidates.states(dtype=torch.float64).reshape(-1, problem.dynamics.state_dim)
    log.info("%s: Algorithm 1 on %d candidates", problem.name, states.shape[0])
    track = {ns.name: ns.state for ns in problem.named_states}
    values: dict[str, ValueFunction] = dict(grid_values) if neural is None else dict(neural)
    if neural is None:
        result, extra = propagate(problem, values, states, settings=settings, track=track), {}
    else:
        result, extra = certified_from_config(cfg, problem, neural, grid_values, states, settings, track)
    report = {**ras_report(problem, result, candidates), **extra}
    if int(cfg.robustness.seeds) > 0:
        report["robustness"] = _robustness(cfg, problem, values, grid_values, states, result)
    _write(cfg, out, problem, result, states, candidates, values, report)
    log.info(
        "%s: %d of %d accepted in %d iterations (%.2f s)",
        problem.name, report["accepted"], report["candidates"], report["iterations"], report["propagation_seconds"],
    )
    return report
