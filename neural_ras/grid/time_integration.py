"""TVD Runge-Kutta time stepping (Shu & Osher 1988) in time-to-go ``tau``, CFL limited.

Every Shu-Osher stage has the form ``V_{s+1} = a V_0 + (1 - a) (V_s + dt L(V_s))`` with
``a = 0`` (TVD-RK1, forward Euler), ``0, 1/2`` (TVD-RK2) or ``0, 3/4, 1/3`` (TVD-RK3).
:func:`tvd_rk_step` is a pure function of tensors, so the solver can compile a whole step
(every stage's derivatives and Hamiltonian, plus the post-processing) into one call; ``dt`` is a
0-d tensor so that the shortened last step of a frame never triggers a recompilation.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import torch
from torch import Tensor

RhsFunction = Callable[[Tensor], Tensor]
"""``L(V)``: node values -> ``dV/dtau`` at every node."""
StepFunction = Callable[..., Tensor]
"""``step(values, dt, *fields) -> values`` after one full (post-processed) step."""

RK_STAGE_WEIGHTS: dict[int, tuple[float, ...]] = {
    1: (0.0,),
    2: (0.0, 0.5),
    3: (0.0, 0.75, 1.0 / 3.0),
}
"""The ``a`` of each stage for TVD-RK1, TVD-RK2 (Heun) and TVD-RK3."""


def check_rk_order(order: int) -> int:
    """Validate a TVD-RK order (1, 2 or 3)."""
    if order not in RK_STAGE_WEIGHTS:
        raise ValueError(f"rk_order must be one of {sorted(RK_STAGE_WEIGHTS)}, got {order!r}")
    return order


def tvd_rk_step(rhs: RhsFunction, values: Tensor, dt: Tensor | float, order: int) -> Tensor:
    """One TVD-RK step of ``dV/dtau = rhs(V)`` of length ``dt``."""
    current = values
    for a in RK_STAGE_WEIGHTS[check_rk_order(order)]:
        euler = current + dt * rhs(current)
        current = euler if a == 0.0 else a * values + (1.0 - a) * euler
    return current


def substeps(duration: float, max_dt: float) -> list[float]:
    """Split ``duration`` into CFL-limited steps: full ``max_dt`` steps then one shortened step.

    A remainder below ``1e-9 max_dt`` is absorbed into the previous step so that no step is
    vanishingly small; the steps always sum to ``duration``.
    """
    if duration <= 0:
        return []
    if not math.isfinite(max_dt):
        return [duration]
    count = max(1, math.ceil(duration / max_dt - 1e-9))
    steps = [max_dt] * (count - 1)
    steps.append(duration - max_dt * (count - 1))
    return steps


def advance(
    step: StepFunction,
    values: Tensor,
    duration: float,
    max_dt: float,
    fields: Sequence[Tensor] = (),
    after: Callable[[Tensor], Tensor] | None = None,
) -> tuple[Tensor, int]:
    """Integrate ``duration`` of time-to-go with ``step(values, dt, *fields)``, landing exactly on its end.

    ``after`` (optional) runs on the values after every step (e.g. freezing diverged R-CLVF nodes).

    Returns:
        The values at the end and the number of steps taken.
    """
    steps = substeps(duration, max_dt)
    for dt in steps:
        values = step(values, torch.tensor(dt, dtype=values.dtype, device=values.device), *fields)
        if after is not None:
            values = after(values)
    return values, len(steps)
