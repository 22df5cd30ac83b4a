"""``neural-ras-ras values=neural``: the networks' certified run as configured, with everything the
falsification gate and the controller spec need to repeat it (:func:`certified_from_config`)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from omegaconf import DictConfig
from torch import Tensor

from neural_ras.certification import (
    CertificationSettings,
    NeuralMargin,
    certified_run,
    grid_checks,
    neural_margin,
    neural_problem,
)
from neural_ras.configs import to_plain
from neural_ras.grid.value_function import GridValueFunction
from neural_ras.neural.value_function import NeuralValueFunction
from neural_ras.problem import Problem
from neural_ras.propagation import PropagationSettings, RASResult, StepCheck
from neural_ras.validation import check_number
from neural_ras.workflows.common import instantiate_settings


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


@dataclass
class CertifiedRun:
    """A certified run and how to repeat it: its ``result`` (the certified set; ``settings`` the neural
    runs'), the report's ``extra`` fields, the ``problem`` its ACSs used (the neural stabilize rate
    applied), its grid ``checks`` and the ``im_level`` its loop ran with."""

    result: RASResult
    extra: dict[str, Any]
    problem: Problem
    checks: list[StepCheck]
    im_level: float | None


def certified_from_config(
    cfg: DictConfig,
    problem: Problem,
    neural_values: Mapping[str, NeuralValueFunction],
    grid_values: Mapping[str, GridValueFunction],
    states: Tensor,
    settings: PropagationSettings,
    track: Mapping[str, Sequence[float] | Tensor] | None = None,
) -> CertifiedRun:
    """The certified run as configured (``cfg.certification``, ``cfg.compare_grid``, ``cfg.neural_margin``,
    ``cfg.neural_stabilize_rate``); the report's extra fields are ``certification`` (the
    :class:`~neural_ras.certification.CertificationReport`), ``neural_margin`` and ``neural_stabilize_rate``."""
    certification: CertificationSettings = instantiate_settings(cfg.certification, "certification")
    margin, rate = neural_options_from_config(cfg, problem, neural_values, grid_values, settings)
    out = certified_run(
        problem, neural_values, grid_values, states, settings=settings, certification=certification,
        compare_grid=bool(cfg.compare_grid), track=track, margin=margin, stabilize_rate=rate,
    )
    extra = {"values": "neural", "runs": str(cfg.runs), "certification": out.report.to_json(),
             "neural_margin": margin.to_json() if margin is not None else None, "neural_stabilize_rate": rate}
    checks = grid_checks(problem, grid_values, certification, mode=out.result.mode)
    return CertifiedRun(out.result, extra, neural_problem(problem, rate), checks, certification.run_im_level)
