"""The training module's option sections (``loss``, ``train_step``, ``supervision``, ``init``), checked once.

Each section of the training config is a mapping; :func:`section` rejects unknown keys and builds the
frozen dataclass below, whose ``__post_init__`` checks the values. Defaults are the shipped ones: the
residual loss alone, closed-form reverse derivatives, no supervision, no warm start.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields
from typing import Any, TypeVar

from neural_ras.neural.derivatives import DERIVATIVE_MODES
from neural_ras.neural.losses import NORMS

T = TypeVar("T")


def checked(name: str, cfg: Mapping[str, Any] | None, keys: Sequence[str]) -> dict[str, Any]:
    """``cfg`` as a dict, with a ValueError naming any key not in ``keys``."""
    cfg = dict(cfg or {})
    unknown = sorted(set(cfg) - set(keys))
    if unknown:
        raise ValueError(f"{name} has unknown keys {unknown}; expected some of {list(keys)}")
    return cfg


def section(cls: type[T], name: str, cfg: Mapping[str, Any] | None) -> T:
    """The options ``cls`` of config section ``name`` (None: the defaults)."""
    return cls(**checked(name, cfg, [f.name for f in fields(cls)]))


def _positive_int(name: str, value: Any, minimum: int = 1) -> None:
    if not isinstance(value, int) or isinstance(value, bool) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")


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
        if not self.residual_power >= 0:
            raise ValueError(f"loss.residual_power must be >= 0, got {self.residual_power}")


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
        if not self.weight >= 0 or not self.dt > 0:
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
        if self.kind == "coarse_grid" and self.steps == 0:
            raise ValueError("init.kind=coarse_grid needs init.steps > 0 warm-start steps")

    @property
    def warm_steps(self) -> int:
        """Steps of regression onto the coarse grid (0 without a warm start)."""
        return self.steps if self.kind == "coarse_grid" else 0
