"""The ``ValueFunction`` protocol and the names of a problem's values: what every floor above consumes.

Grid value functions (:class:`neural_ras.grid.value_function.GridValueFunction`) and neural ones
(:class:`neural_ras.neural.value_function.NeuralValueFunction`) implement the protocol; nothing
downstream may depend on where a value function came from. Callers that need the value and its
gradients at the same states use ``evaluate`` (one pass) rather than ``value`` followed by ``gradients``.

Value names (:class:`ValueName`, the one parser of them): ``reach_<i>`` is target ``i``'s reach tube,
``avoid_<j>`` windowed obstacle ``j``'s avoid value (both 1-based, as in the paper), ``avoid_forever``
the forever obstacle's converged avoid value, ``rclvf`` the R-CLVF of the POI and ``reach_avoid`` the
classic reach-avoid value (for comparison figures only). Robust mode (:mod:`neural_ras.propagation`)
adds ``chain_<i>``, target ``i``'s *chained* value (reach target ``i`` at its deadline at a point from
which the rest of the task can still be completed, avoiding the forever obstacle on the way), and
``finish``, the value of entering ``I_M`` after the last deadline while avoiding the forever obstacle.

Conventions:
    * value time ``t <= 0`` with terminal time 0 (the paper's); a value of horizon ``T`` is defined
      on ``[-T, 0]``; stationary values (avoid forever, R-CLVF) ignore ``t`` and have ``dV/dt = 0``.
      A query at ``t > 0``, at NaN or (finite horizon) below ``-T`` is a ValueError.
    * a stationary value whose ``meta["converged"]`` is False (the solver stopped at its
      ``max_horizon``) is an approximation; :func:`warn_if_unconverged` says so where one is used.
    * signs: ``V <= 0`` is good (reachable / avoidable / inside the SRCIS) for every kind.
    * shapes: states ``(N, n)``, values ``(N,)``, ``dV/dx`` ``(N, n)``, ``dV/dt`` ``(N,)``.

Capability: a value function's ``grid`` is the grid of the node values it interpolates, None for one defined
everywhere (a network). One with a grid takes a caller's :class:`~neural_ras.domain.StencilCache` in ``value``
and ``evaluate`` (:func:`evaluate_at`, :func:`value_at`), and lends its nodes where a node field is needed
(held-step margins, chained targets).
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import torch
from torch import Tensor

from neural_ras.domain import Grid, StencilCache

CAP_ROUNDING = 1e-9
"""Relative distance below an R-CLVF's divergence cap within which a value counts as capped (values
interpolated between capped nodes land a rounding error below the cap)."""


def below_cap(values: Tensor, cap: float) -> Tensor:
    """``(N,)`` bool: ``values`` finite and below ``cap`` by more than rounding (inside ``D_gamma``)."""
    limit = cap - CAP_ROUNDING * abs(cap) if cap != float("inf") else cap
    return torch.isfinite(values) & (values < limit)


VALUE_KINDS: tuple[str, ...] = ("reach", "avoid", "avoid_forever", "reach_avoid", "rclvf")
"""What a value function is (its VI): the ``kind`` of every value function."""
STATIONARY_KINDS: tuple[str, ...] = ("avoid_forever", "rclvf")
FAMILIES: tuple[str, ...] = ("reach", "avoid", "chain", "avoid_forever", "rclvf", "reach_avoid", "finish")
"""What a value is for in a problem: the first part of its name."""
INDEXED_FAMILIES: tuple[str, ...] = ("reach", "avoid", "chain")
"""Families with one value per target (``reach_<i>``, ``chain_<i>``) or windowed obstacle (``avoid_<j>``)."""
_UNINDEXED = ("avoid_forever", "rclvf", "reach_avoid", "finish")
CHAINED_FAMILIES: tuple[str, ...] = ("chain", "finish")
"""Robust mode's values whose target is another value function (:mod:`neural_ras.chaining`)."""


@dataclass(frozen=True)
class ValueName:
    """A parsed value name.

    Attributes:
        family: one of :data:`FAMILIES`.
        index: the 1-based target (``reach``, ``chain``) or windowed-obstacle (``avoid``) index; None
            for the other families.
    """

    family: str
    index: int | None = None

    def __post_init__(self) -> None:
        if self.family not in FAMILIES:
            raise ValueError(f"unknown value family {self.family!r}; expected one of {list(FAMILIES)}")
        indexed = self.family in INDEXED_FAMILIES
        if indexed != (self.index is not None):
            raise ValueError(f"a {self.family} value {'needs' if indexed else 'takes no'} an index")
        if self.index is not None and self.index < 1:
            raise ValueError(f"value indices are 1-based, got {self.family}_{self.index}")

    @classmethod
    def parse(cls, name: str | ValueName) -> ValueName:
        """``"reach_2"`` -> ``ValueName("reach", 2)``; a ValueError names what is expected otherwise."""
        if isinstance(name, ValueName):
            return name
        text = str(name)
        if text in _UNINDEXED:
            return cls(text)
        family, _, index = text.rpartition("_")
        if family in INDEXED_FAMILIES and index.isdigit() and int(index) >= 1 and index == str(int(index)):
            return cls(family, int(index))
        raise ValueError(
            f"unknown value name {text!r}; expected reach_<i>, avoid_<j>, chain_<i> (i, j = 1, 2, ...), "
            "avoid_forever, rclvf, finish or reach_avoid"
        )

    @property
    def stationary(self) -> bool:
        """Whether the value is converged (read at one frame, ``dV/dt = 0``)."""
        return self.family in STATIONARY_KINDS

    @property
    def chained(self) -> bool:
        """Whether the value is one of robust mode's chained values (:data:`CHAINED_FAMILIES`)."""
        return self.family in CHAINED_FAMILIES

    def __str__(self) -> str:
        return self.family if self.index is None else f"{self.family}_{self.index}"


@runtime_checkable
class ValueFunction(Protocol):
    """A Hamilton-Jacobi value function queried at batched states and one value time.

    Attributes:
        kind: one of :data:`VALUE_KINDS`.
        horizon: ``T`` for finite-horizon kinds (defined on ``t in [-T, 0]``), ``inf`` for stationary ones.
        meta: free-form metadata; the R-CLVF carries ``gamma`` and ``a`` (the offset of ``h``) and
            ``divergence_cap`` (values at or above it are outside ``D_gamma``).
        grid: the grid of the node values it interpolates; None where it is defined everywhere (a network).
    """

    kind: str
    horizon: float
    meta: dict[str, Any]
    grid: Grid | None

    def value(self, states: Tensor, t: float) -> Tensor:
        """``V(x, t)``: states ``(N, n)`` -> ``(N,)`` (NaN where undefined, e.g. off the grid)."""
        ...

    def gradients(self, states: Tensor, t: float) -> tuple[Tensor, Tensor]:
        """``(dV/dx, dV/dt)`` at ``(states, t)``: ``(N, n)`` and ``(N,)``."""
        ...

    def evaluate(self, states: Tensor, t: float) -> tuple[Tensor, Tensor, Tensor]:
        """``(V, dV/dx, dV/dt)`` at ``(states, t)`` in one call: ``(N,)``, ``(N, n)``, ``(N,)``.

        Must equal ``(value(states, t), *gradients(states, t))`` exactly; it exists so that an
        implementation can share the work (one interpolation stencil, one network pass) when a
        caller needs all three, as every admissible control set does.
        """
        ...


def evaluate_at(
    value_function: ValueFunction, states: Tensor, t: float, stencils: StencilCache | None = None
) -> tuple[Tensor, Tensor, Tensor]:
    """``value_function.evaluate(states, t)``, through the caller's ``stencils`` where it interpolates node
    values (its ``grid`` is not None): every grid value read at the same states shares one stencil."""
    if stencils is None or getattr(value_function, "grid", None) is None:
        return value_function.evaluate(states, t)
    return value_function.evaluate(states, t, stencils)


def value_at(value_function: ValueFunction, states: Tensor, t: float, stencils: StencilCache | None = None) -> Tensor:
    """``value_function.value(states, t)``, through ``stencils`` as :func:`evaluate_at` does."""
    if stencils is None or getattr(value_function, "grid", None) is None:
        return value_function.value(states, t)
    return value_function.value(states, t, stencils)


def storage_error(value_function: ValueFunction) -> float:
    """The most ``value_function`` answers differ from the value it was given, by the way it is kept: a grid
    value stored rounded (:attr:`~neural_ras.grid.value_function.GridValueFunction.storage_error`); 0 for one
    that keeps no rounded copy (a network, a closed form)."""
    return float(getattr(value_function, "storage_error", 0.0))


class UnconvergedValueWarning(UserWarning):
    """A converged kind (avoid_forever, rclvf) that did not converge is being used."""


def warn_if_unconverged(values: Mapping[str, Any], user: str) -> None:
    """Warn (:class:`UnconvergedValueWarning`, once per value and file: the message names them) for every
    stationary value in ``values`` whose ``meta["converged"]`` is False; ``user`` says what uses it."""
    for name, vf in values.items():
        meta = getattr(vf, "meta", None) or {}
        if getattr(vf, "kind", None) in STATIONARY_KINDS and meta.get("converged") is False:
            source = getattr(vf, "path", None)
            where = f" ({source})" if source is not None else ""
            warnings.warn(
                f"{user} uses {name}{where}, which did not converge (meta converged: false: the solver stopped at "
                "its max_horizon), so its values only approximate the converged ones; re-solve it with a larger "
                "solver.max_horizon or a looser solver.convergence_tol",
                UnconvergedValueWarning,
                stacklevel=3,
            )
