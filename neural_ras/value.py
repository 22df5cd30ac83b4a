"""The ``ValueFunction`` protocol: what admissible control sets and Algorithm 1 consume.

Grid value functions (:class:`neural_ras.grid.value_function.GridValueFunction`) and neural ones
implement it; nothing downstream may depend on where a value function came from. Callers that need
the value and its gradients at the same states use ``evaluate`` (one pass) rather than ``value``
followed by ``gradients``.

Conventions:
    * value time ``t <= 0`` with terminal time 0 (the paper's); a value of horizon ``T`` is defined
      on ``[-T, 0]``; stationary values (avoid forever, R-CLVF) ignore ``t`` and have ``dV/dt = 0``.
    * signs: ``V <= 0`` is good (reachable / avoidable / inside the SRCIS) for every kind.
    * shapes: states ``(N, n)``, values ``(N,)``, ``dV/dx`` ``(N, n)``, ``dV/dt`` ``(N,)``.
"""

from __future__ import annotations

from typing import Any, Literal, Protocol, runtime_checkable

from torch import Tensor

ValueKind = Literal["reach", "avoid", "avoid_forever", "reach_avoid", "rclvf"]
VALUE_KINDS: tuple[str, ...] = ("reach", "avoid", "avoid_forever", "reach_avoid", "rclvf")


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
