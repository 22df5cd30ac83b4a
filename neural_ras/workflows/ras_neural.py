"""``neural-ras-ras source=neural``: the networks' certified run as configured, with everything the
falsification gate and the controller spec need to repeat it (:func:`certified_from_config`), and the
run of either source as one object (:class:`RASRun`)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from omegaconf import DictConfig
from torch import Tensor

from neural_ras.certification import (
    CertificationSettings,
    certified_run,
    grid_checks,
    neural_problem,
)
from neural_ras.certification.neural_runs import margin_of
from neural_ras.certification.settings import NeuralRunSettings
from neural_ras.configs import section
from neural_ras.grid.value_function import GridValueFunction
from neural_ras.neural.value_function import NeuralValueFunction
from neural_ras.problem import Problem
from neural_ras.propagation import PropagationSettings, RASResult, StepCheck
from neural_ras.workflows.common import instantiate_settings


@dataclass
class RASRun:
    """A run of ``neural-ras-ras`` and how to repeat it: its ``result`` (the accepted set; of a certified run
    the certified set, ``settings`` the neural runs'), the report's ``extra`` fields, the ``problem`` its ACSs
    used (the neural stabilize rate applied), its grid ``checks`` (none for the grid's own values) and the
    ``im_level`` its loop ran with (None: the result's)."""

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
) -> RASRun:
    """The certified run as configured (``cfg.certification``, ``cfg.compare_grid``, ``cfg.neural``); the report's
    extra fields are ``certification`` (the :class:`~neural_ras.certification.CertificationReport`),
    ``neural_margin`` and ``neural_stabilize_rate``."""
    certification: CertificationSettings = instantiate_settings(cfg.certification, "certification")
    options = section(NeuralRunSettings, "neural", cfg.neural)
    margin = margin_of(problem, neural_values, grid_values, settings, options)
    rate = options.stabilize_rate
    out = certified_run(
        problem, neural_values, grid_values, states, settings=settings, certification=certification,
        compare_grid=bool(cfg.compare_grid), track=track, margin=margin, stabilize_rate=rate,
    )
    extra = {"source": "neural", "runs": str(cfg.runs), "certification": out.report.to_json(),
             "neural_margin": margin.to_json() if margin is not None else None, "neural_stabilize_rate": rate}
    checks = grid_checks(problem, grid_values, certification, mode=out.result.mode)
    return RASRun(out.result, extra, neural_problem(problem, rate), checks, certification.run_im_level)
