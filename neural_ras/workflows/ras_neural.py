"""``neural-ras-ras source=neural``: the networks' certified run as configured, with everything the
falsification gate and the controller spec need to repeat it (:func:`certified_from_config`)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

from omegaconf import DictConfig
from torch import Tensor

from neural_ras.certification.runs import RASRun, neural_run
from neural_ras.certification.settings import NeuralRunSettings
from neural_ras.configs import section
from neural_ras.grid.value_function import GridValueFunction
from neural_ras.neural.value_function import NeuralValueFunction
from neural_ras.problem import Problem
from neural_ras.propagation import PropagationSettings
from neural_ras.workflows.common import instantiate_settings


def certified_from_config(
    cfg: DictConfig,
    problem: Problem,
    neural_values: Mapping[str, NeuralValueFunction],
    grid_values: Mapping[str, GridValueFunction],
    states: Tensor,
    settings: PropagationSettings,
    track: Mapping[str, Sequence[float] | Tensor] | None = None,
) -> RASRun:
    """The certified run as configured (``cfg.certification``, ``cfg.compare_grid``, ``cfg.neural``,
    :func:`~neural_ras.certification.runs.neural_run`); the report's extra fields gain ``runs``."""
    run = neural_run(
        problem, neural_values, grid_values, states, settings,
        certification=instantiate_settings(cfg.certification, "certification"),
        options=section(NeuralRunSettings, "neural", cfg.neural), compare_grid=bool(cfg.compare_grid), track=track,
    )
    run.extra["runs"] = str(cfg.runs)
    return run
