"""The ``ValueFunction`` protocol and the names of a problem's values: what every floor above consumes.

Grid value functions (:class:`neural_ras.grid.value_function.GridValueFunction`) and neural ones
(:class:`neural_ras.neural.value_function.NeuralValueFunction`) implement the protocol; nothing
downstream may depend on where a value function came from. Callers that need the value and its
gradients at the same states use ``evaluate`` (one pass) rather than ``value`` followed by ``gradients``.

Value names (:class:`ValueName`, the one parser of them): ``reach_<i>`` is target ``i``'s reach tube,
``avoid_<j>`` windowed obstacle ``j``'s avoid value (both 1-based, as in the paper), ``avoid_forever``
the forever obstacle's converged avoid value, ``rclvf`` the R-CLVF of the POI and ``reach_avoid`` the
classic reach-avoid value (for comparison figures only).

Conventions:
    * value time ``t <= 0`` with terminal time 0 (the paper's); a value of horizon ``T`` is defined
      on ``[-T, 0]``; stationary values (avoid forever, R-CLVF) ignore ``t`` and have ``dV/dt = 0``.
      A query at ``t > 0``, at NaN or (finite horizon) below ``-T`` is a ValueError.
    * a stationary value whose ``meta["converged"]`` is False (the solver stopped at its
      ``max_horizon``) is an approximation; :func:`warn_if_unconverged` says so where one is used.
    * signs: ``V <= 0`` is good (reachable / avoidable / inside the SRCIS) for every kind.
    * shapes: states ``(N, n)``, values ``(N,)``, ``dV/dx`` ``(N, n)``, ``dV/dt`` ``(N,)``.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

from torch import Tensor

VALUE_KINDS: tuple[str, ...] = ("reach", "avoid", "avoid_forever", "reach_avoid", "rclvf")
STATIONARY_KINDS: tuple[str, ...] = ("avoid_forever", "rclvf")
INDEXED_KINDS: tuple[str, ...] = ("reach", "avoid")
"""Kinds with one value per target (``reach_<i>``) or windowed obstacle (``avoid_<j>``)."""


@dataclass(frozen=True)
class ValueName:
    """A parsed value name.

    Attributes:
        kind: one of :data:`VALUE_KINDS`.
        index: the 1-based target (``reach``) or windowed-obstacle (``avoid``) index; None for the
            other kinds.
    """

    kind: str
    index: int | None = None

    def __post_init__(self) -> None:
        if self.kind not in VALUE_KINDS:
            raise ValueError(f"unknown value kind {self.kind!r}; expected one of {list(VALUE_KINDS)}")
        if (self.kind in INDEXED_KINDS) != (self.index is not None):
            raise ValueError(f"a {self.kind} value {'needs' if self.kind in INDEXED_KINDS else 'takes no'} an index")
        if self.index is not None and self.index < 1:
            raise ValueError(f"value indices are 1-based, got {self.kind}_{self.index}")

    @classmethod
    def parse(cls, name: str | ValueName) -> ValueName:
        """``"reach_2"`` -> ``ValueName("reach", 2)``; a ValueError names what is expected otherwise."""
        if isinstance(name, ValueName):
            return name
        text = str(name)
        if text in ("avoid_forever", "rclvf", "reach_avoid"):
            return cls(text)
        kind, _, index = text.rpartition("_")
        if kind in INDEXED_KINDS and index.isdigit() and int(index) >= 1 and index == str(int(index)):
            return cls(kind, int(index))
        raise ValueError(
            f"unknown value name {text!r}; expected reach_<i>, avoid_<j> (i, j = 1, 2, ...), avoid_forever, rclvf "
            "or reach_avoid"
        )

    @property
    def stationary(self) -> bool:
        """Whether the value is converged (read at one frame, ``dV/dt = 0``)."""
        return self.kind in STATIONARY_KINDS

    def __str__(self) -> str:
        return self.kind if self.index is None else f"{self.kind}_{self.index}"


def value_kind(name: str | ValueName) -> str:
    """The kind of value ``name`` (``"reach_2"`` -> ``"reach"``)."""
    return ValueName.parse(name).kind


@runtime_checkable
class ValueFunction(Protocol):
    """A Hamilton-Jacobi value function queried at batched states and one value time.

    Attributes:
        kind: one of :data:`VALUE_KINDS`.
        horizon: ``T`` for finite-horizon kinds (defined on ``t in [-T, 0]``), ``inf`` for stationary ones.
        meta: free-form metadata; the R-CLVF carries ``gamma`` and ``a`` (the offset of ``h``) and
            ``divergence_cap`` (values at or above it are outside ``D_gamma``).
    """

    kind: str
    horizon: float
    meta: dict[str, Any]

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
