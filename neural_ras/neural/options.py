"""The training config's sections as frozen settings, each default written once, here.

``model``, ``value_settings``, ``optim``, ``loss``, ``train_step``, ``supervision`` and ``init`` are the
dataclasses below (``sampler`` is :class:`~neural_ras.neural.sampler_options.SamplerOptions`,
``validation`` :class:`~neural_ras.neural.reference_options.ValidationSettings`). Each ``__post_init__``
checks its values with a message naming the key (``model.width must be an integer >= 1, got 0``).
``neural-ras-train``'s config schemas are made from these classes
(:func:`neural_ras.configs.structured`), so the shipped YAML holds only what differs from them;
:func:`neural_ras.configs.section` builds one from a plain mapping (a checkpoint's hyperparameters, a
test's dict).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from neural_ras.grid.settings import ACCURACY_PRESETS
from neural_ras.neural.derivatives import DERIVATIVE_MODES
from neural_ras.neural.losses import NORMS
from neural_ras.validation import check_number, check_numbers


def check_choice(label: str, value: Any, choices: Sequence[Any]) -> Any:
    """``value`` if it is one of ``choices``, else a ValueError naming ``label`` and the choices."""
    if isinstance(value, bool) or value not in choices:
        raise ValueError(f"{label} must be one of {list(choices)}, got {value!r}")
    return value


def check_flag(label: str, value: Any) -> bool:
    """``value`` if it is a bool, else a ValueError naming ``label``."""
    if not isinstance(value, bool):
        raise ValueError(f"{label} must be true or false, got {value!r}")
    return value


def _positive_int(name: str, value: Any, minimum: int = 1) -> None:
    check_number(name, value, minimum=minimum, integer=True)


@dataclass(frozen=True)
class ModelOptions:
    """The SIREN (:class:`~neural_ras.neural.siren.Siren`): ``depth`` sine layers of ``width`` units at
    frequency ``omega_0`` (the first at ``first_omega_0``; null: ``omega_0``), the output scaled by
    ``output_scale``: ``V = l + (tau / T) output_scale NN`` with the exact boundary."""

    width: int = 64
    depth: int = 3
    omega_0: float = 30.0
    first_omega_0: float | None = 30.0
    output_scale: float = 1.0

    def __post_init__(self) -> None:
        _positive_int("model.width", self.width)
        _positive_int("model.depth", self.depth)
        check_number("model.omega_0", self.omega_0, minimum=0, strict_minimum=True)
        check_number("model.first_omega_0", self.first_omega_0, minimum=0, strict_minimum=True, allow_none=True)
        check_number("model.output_scale", self.output_scale, minimum=0, strict_minimum=True)


BOUNDARIES = ("exact", "soft")


@dataclass(frozen=True)
class ValueSettings:
    """How one value is trained (``value_settings``, with ``per_value.<name>`` on top of it).

    ``horizon``: the training horizon of a converged value (``avoid_forever``, ``rclvf``; null for reach and
    avoid tubes, whose horizon is the problem's); ``rclvf_offset``: ``a`` of ``h = ||x - p|| - a`` (null: the
    problem's, else the grid reference's); ``divergence_cap``: the R-CLVF's cap (``> max h``; values learnt
    as ``min(V, cap)``); ``boundary``: ``exact`` (``V = l + (tau/T) NN``) or ``soft`` (a terminal loss);
    ``one_sided``: the VI's bound ``V <= r`` / ``V >= l`` by construction. Robust mode's ``chain_i`` and
    ``finish``: ``chained_to``, the folder holding the value each is chained to; ``chain_margin_cells``, the
    chained target's margin (null: the grid solver's); ``control_reserve``, the share of the control box
    held back (null: :func:`~neural_ras.dynamics.resolved_control_reserve`)."""

    horizon: float | None = None
    rclvf_offset: float | None = None
    divergence_cap: float | None = None
    boundary: str = "exact"
    one_sided: bool = False
    chained_to: str | None = None
    chain_margin_cells: float | None = None
    control_reserve: float | None = None

    def __post_init__(self) -> None:
        check_number("value_settings.horizon", self.horizon, minimum=0, strict_minimum=True, allow_none=True)
        for key in ("rclvf_offset", "divergence_cap", "chain_margin_cells"):
            check_number(f"value_settings.{key}", getattr(self, key), minimum=0, allow_none=True)
        check_choice("value_settings.boundary", self.boundary, BOUNDARIES)
        check_flag("value_settings.one_sided", self.one_sided)
        if self.chained_to is not None and not isinstance(self.chained_to, str):
            raise ValueError(f"value_settings.chained_to must be a folder (a string) or null, got {self.chained_to!r}")
        reserve = check_number("value_settings.control_reserve", self.control_reserve, minimum=0, allow_none=True)
        if reserve is not None and not reserve < 1:
            raise ValueError(f"value_settings.control_reserve must be in [0, 1), got {reserve!r}")


@dataclass(frozen=True)
class OptimOptions:
    """Adam at ``lr`` with ``weight_decay``: an optional linear warm-up over ``warmup_steps``, then a cosine
    decay to ``lr_final`` at ``trainer.max_steps`` (:func:`~neural_ras.neural.module.lr_factor`)."""

    lr: float = 1.0e-4
    lr_final: float = 1.0e-5
    weight_decay: float = 0.0
    warmup_steps: int = 0

    def __post_init__(self) -> None:
        check_number("optim.lr", self.lr, minimum=0, strict_minimum=True)
        check_number("optim.lr_final", self.lr_final, minimum=0)
        check_number("optim.weight_decay", self.weight_decay, minimum=0)
        _positive_int("optim.warmup_steps", self.warmup_steps, minimum=0)


@dataclass(frozen=True)
class LossOptions:
    """``norm`` (``l2`` mean square or ``l1`` mean absolute residual), ``terminal_weight`` (soft boundary
    only), ``residual_power`` (weights ``(|r| / mean |r|)^power`` toward the large residuals; 0: none)."""

    norm: str = "l2"
    terminal_weight: float = 1.0
    residual_power: float = 0.0

    def __post_init__(self) -> None:
        if self.norm not in NORMS:
            raise ValueError(f"loss.norm must be 'l1' or 'l2', got {self.norm!r}")
        check_number("loss.terminal_weight", self.terminal_weight, minimum=0)
        check_number("loss.residual_power", self.residual_power, minimum=0)


@dataclass(frozen=True)
class StepOptions:
    """``derivatives``: how the residual gets ``dV/dx``, ``dV/dtau`` (:mod:`neural_ras.neural.derivatives`:
    ``reverse``, the closed-form vector-Jacobian chain; ``forward``; ``autograd``, the double backward);
    ``compile``: ``torch.compile`` the closed-form residual at the first training step."""

    derivatives: str = "reverse"
    compile: bool = False

    def __post_init__(self) -> None:
        if self.derivatives not in DERIVATIVE_MODES:
            raise ValueError(
                f"train_step.derivatives must be one of {list(DERIVATIVE_MODES)}, got {self.derivatives!r}"
            )
        check_flag("train_step.compile", self.compile)
        if self.compile and self.derivatives == "autograd":
            raise ValueError("train_step.compile needs closed-form derivatives (reverse or forward), not autograd")


@dataclass(frozen=True)
class SupervisionOptions:
    """``kind``: ``none`` or ``rollouts`` (reach tubes: a one-sided hinge of weight ``weight`` pulls ``V``
    below the upper bounds of ``count`` rollouts of the network's HJ-optimal control, held for ``dt``,
    every ``every`` steps; :mod:`neural_ras.neural.rollouts`)."""

    kind: str = "none"
    weight: float = 1.0
    count: int = 256
    dt: float = 0.05
    every: int = 1

    def __post_init__(self) -> None:
        if self.kind not in ("none", "rollouts"):
            raise ValueError(f"supervision.kind must be 'none' or 'rollouts', got {self.kind!r}")
        if not self.weight >= 0 or not self.dt > 0 or not math.isfinite(self.weight + self.dt):
            raise ValueError(f"supervision needs weight >= 0 and dt > 0, got {self.weight}, {self.dt}")
        _positive_int("supervision.count", self.count)
        _positive_int("supervision.every", self.every)


@dataclass(frozen=True)
class InitOptions:
    """``kind``: ``none`` or ``coarse_grid`` (the first ``steps`` steps regress the network onto a grid value
    solved on ``grid_shape`` (null: the validation grid's) with solver preset ``accuracy``, on ``levels``
    time levels per batch; :mod:`neural_ras.neural.warm_start`)."""

    kind: str = "none"
    steps: int = 0
    levels: int = 8
    grid_shape: Sequence[int] | None = None
    accuracy: str = "medium"

    def __post_init__(self) -> None:
        if self.kind not in ("none", "coarse_grid"):
            raise ValueError(f"init.kind must be 'none' or 'coarse_grid', got {self.kind!r}")
        _positive_int("init.steps", self.steps, minimum=0)
        _positive_int("init.levels", self.levels)
        if self.grid_shape is not None:
            check_numbers("init.grid_shape", self.grid_shape, minimum=2, integer=True)
        check_choice("init.accuracy", self.accuracy, list(ACCURACY_PRESETS))
        if self.kind == "coarse_grid" and self.steps == 0:
            raise ValueError("init.kind=coarse_grid needs init.steps > 0 warm-start steps")

    @property
    def warm_steps(self) -> int:
        """Steps of regression onto the coarse grid (0 without a warm start)."""
        return self.steps if self.kind == "coarse_grid" else 0
