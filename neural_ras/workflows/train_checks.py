"""What a ``neural-ras-train`` config selects and whether it is sound, checked before any work
(:func:`check_config`): the value names (one value, or the value sets ``paper`` and ``robust`` in solve order),
each value's settings and module (a bad model, sampler, optimiser, loss or value setting fails here), and a
chained value's target."""

from __future__ import annotations

import dataclasses
import logging
from pathlib import Path
from typing import Any

from omegaconf import DictConfig
from torch import Tensor

from neural_ras.chaining import solve_order
from neural_ras.configs import section, to_plain
from neural_ras.metrics import GridReference
from neural_ras.neural.collocation import curriculum_share
from neural_ras.neural.module import ValueFunctionModule
from neural_ras.neural.options import ValueSettings
from neural_ras.neural.reference_options import ValidationSettings
from neural_ras.neural.sampler_options import SamplerOptions
from neural_ras.problem import Problem
from neural_ras.propagation.modes import resolve_mode
from neural_ras.validation import check_number
from neural_ras.workflows.chained_targets import chained_target
from neural_ras.workflows.config_store import RENAMED_VALUES
from neural_ras.workflows.references import check_per_value, value_settings_for

log = logging.getLogger("neural_ras.train")
VALUE_SETS = ("paper", "robust")
"""``value=paper``: the paper's values; ``value=robust``: robust mode's (``chain_i``, ``finish``, ``avoid_j``,
``rclvf``), one run folder each, in solve order."""


def check_config(cfg: DictConfig) -> list[str]:
    """Validate the top-level choices and every selected value's settings (its module is built once, so a
    bad model, sampler, optimiser, loss or value setting fails here, and a chained value's target is
    built) before any long work; return the value names to train (``value=robust``: robust mode's values,
    each after the value it is chained to)."""
    return checked_config(cfg)[0]


Target = tuple[Tensor, float | None] | None
"""A chained value's target field and ``l*`` (:func:`~neural_ras.workflows.chained_targets.chained_target`);
None for the paper's values and for a chained value whose target is built later."""


def _selected(cfg: DictConfig, problem: Problem) -> list[str]:
    """The value names ``cfg.value`` selects (a value set of :data:`VALUE_SETS`: several, in solve order)."""
    names = problem.all_value_names()
    renamed = RENAMED_VALUES["train"].get(("value", str(cfg.value)))
    if renamed is not None and cfg.value not in names:
        raise ValueError(f"value={cfg.value} was renamed: use {renamed}")
    if cfg.value in VALUE_SETS:
        if cfg.ckpt_path:
            raise ValueError(f"ckpt_path resumes one value: set value=<name>, not value={cfg.value}")
        return solve_order(problem, resolve_mode(str(cfg.value), problem).value_names())
    if cfg.value in names:
        return [str(cfg.value)]
    raise ValueError(f"unknown value {cfg.value!r} for problem {problem.name!r}; expected one of {names} or one "
                     f"of {list(VALUE_SETS)}")


def checked_config(cfg: DictConfig) -> tuple[list[str], dict[str, Target]]:
    """:func:`check_config`'s names and each one's target, built once (None where :func:`chained_later`)."""
    problem = Problem.from_config(cfg.problem)
    selected = _selected(cfg, problem)
    check_per_value(problem, cfg.per_value)
    validation_settings(cfg)
    if cfg.ckpt_path and not Path(cfg.ckpt_path).is_file():
        raise FileNotFoundError(f"ckpt_path {cfg.ckpt_path} does not exist")
    if not isinstance(cfg.trainer.max_steps, int) or cfg.trainer.max_steps < 1:
        raise ValueError(f"trainer.max_steps must be >= 1 (an integer), got {cfg.trainer.max_steps!r}")
    check_number("seed", cfg.seed, integer=True)
    _warn_short_curriculum(cfg)
    targets: dict[str, Target] = {}
    for name in selected:
        settings = _checked_settings(cfg, problem, name)
        targets[name] = None if chained_later(cfg, problem, name) else value_target(problem, name, settings)
        value_module(cfg, name, settings, None, targets[name])
    return selected, targets


def validation_settings(cfg: DictConfig) -> ValidationSettings:
    """The run's :class:`ValidationSettings` (its ``validation`` section)."""
    return section(ValidationSettings, "validation", cfg.validation)


def value_target(problem: Problem, name: str, settings: ValueSettings) -> Target:
    """Value ``name``'s target from ``settings.chained_to`` (errors name the value)."""
    try:
        return chained_target(problem, name, settings)
    except ValueError as err:
        raise ValueError(f"value {name}: {err}") from err


def chained_later(cfg: DictConfig, problem: Problem, name: str) -> bool:
    """Whether chained value ``name`` of a ``value=robust`` run is chained to a value this run trains first
    (``chained_to`` left null), so its target exists only once that value is trained."""
    chained = problem.check_value_name(name).chained
    return cfg.value == "robust" and chained and not value_settings_for(cfg, name).chained_to


def _warn_short_curriculum(cfg: DictConfig) -> None:
    """A warning where ``trainer.max_steps`` ends before the curriculum reaches the full horizon: the
    network is then never trained on the tube's far end, and its IoU there is no measure of the method."""
    sampler = section(SamplerOptions, "sampler", cfg.sampler)
    pretrain, curriculum = sampler.pretrain_steps, sampler.curriculum_steps
    steps = int(cfg.trainer.max_steps)
    reached = curriculum_share(steps - 1, pretrain, curriculum)  # at the last step
    if reached < 1.0:
        log.warning(
            "trainer.max_steps=%d ends before the curriculum reaches the full horizon (sampler.pretrain_steps + "
            "sampler.curriculum_steps = %d): the last %.0f %% of the horizon is never trained; scale "
            "sampler.curriculum_steps with trainer.max_steps for a short run", steps, pretrain + curriculum,
            100.0 * (1.0 - reached),
        )


def _checked_settings(cfg: DictConfig, problem: Problem, name: str) -> ValueSettings:
    """Value ``name``'s settings, checked; an R-CLVF offset left to the grid reference is stood in by 0
    (and its cap, which depends on it, checked once the reference has given it)."""
    settings = value_settings_for(cfg, name)
    deferred = (name == "rclvf" and settings.rclvf_offset is None and problem.rclvf_offset is None
                and validation_settings(cfg).reference != "none")
    return dataclasses.replace(settings, rclvf_offset=0.0, divergence_cap=None) if deferred else settings


def value_module(
    cfg: DictConfig,
    name: str,
    settings: ValueSettings,
    reference: GridReference | None,
    target: Target,
    warm_start: Any = None,
) -> ValueFunctionModule:
    """The Lightning module of value ``name`` with ``settings`` as its value settings and ``target`` as a
    chained value's target (None: a placeholder, for checking the other settings; ``warm_start``: the grid
    value of ``init=coarse_grid``, :func:`~neural_ras.workflows.references.warm_start_value`)."""
    try:
        return ValueFunctionModule(
            problem=to_plain(cfg.problem),
            value=name,
            model=to_plain(cfg.model),
            value_settings=dataclasses.asdict(settings),
            sampler=to_plain(cfg.sampler),
            optim=to_plain(cfg.optim),
            loss=to_plain(cfg.loss),
            train_step=to_plain(cfg.train_step),
            supervision=to_plain(cfg.supervision),
            init=to_plain(cfg.init),
            reference=reference,
            warm_start=warm_start,
            target_field=target,
        )
    except ValueError as err:
        raise ValueError(f"value {name}: {err}") from err
