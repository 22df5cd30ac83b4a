"""TVD Runge-Kutta time stepping (Shu & Osher 1988) in time-to-go ``tau``, CFL limited.

Every Shu-Osher stage has the form ``V_{s+1} = a V_0 + (1 - a) (V_s + dt L(V_s))`` with
``a = 0`` (TVD-RK1, forward Euler), ``0, 1/2`` (TVD-RK2) or ``0, 3/4, 1/3`` (TVD-RK3).
:func:`rk_stage` is that stage as a pure function of tensors, with the stage weight ``a``, the step
``dt``, the R-CLVF's ``gamma`` and the bounds a step's result is clamped into all passed as tensors,
so that one (compiled) stage serves every TVD-RK order and every value kind. Scalars are 1-element
tensors: a 0-d tensor would make ``torch.compile`` trace it as a Python number and start over.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch
from torch import Tensor

RhsFunction = Callable[[Tensor], Tensor]
"""``L(V)``: node values -> ``dV/dtau`` at every node."""
StepFunction = Callable[[Tensor, Tensor], Tensor]
"""``step(values, dt) -> values`` after one full (bounded) step; ``dt`` is a 1-element tensor."""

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


def rk_stage(
    rhs: RhsFunction,
    values: Tensor,
    current: Tensor,
    dt: Tensor,
    weight: Tensor,
    gamma: Tensor,
    lower: Tensor,
    upper: Tensor,
) -> Tensor:
    """One Shu-Osher stage of ``dV/dtau = rhs(V) + gamma V``, clamped into ``[lower, upper]``.

    ``max(lower, min(upper, a V_0 + (1 - a) E))`` with ``E = V_s + dt (rhs(V_s) + gamma V_s)``, and ``E``
    itself where ``a = 0``. ``values`` is ``V_0`` (the step's start), ``current`` is ``V_s``; node tensors
    are ``(*shape)``, ``dt``, ``weight`` (``a``) and ``gamma`` are 1-element tensors. The bounds are the
    kind's post-processing: ``min(V, r)`` is ``lower = -inf, upper = r``, ``max(V, c)`` is ``lower = c,
    upper = +inf``, ``max(c, min(r, V))`` both; stages before a step's last take ``-inf, +inf``.
    """
    euler = current + dt * (rhs(current) + gamma * current)
    mixed = torch.where(weight == 0, euler, weight * values + (1 - weight) * euler)
    return torch.maximum(torch.minimum(mixed, upper), lower)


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
    after: Callable[[Tensor], Tensor] | None = None,
) -> tuple[Tensor, int]:
    """Integrate ``duration`` of time-to-go with ``step(values, dt)``, landing exactly on its end.

    ``after`` (optional) runs on the values after every step (e.g. freezing diverged R-CLVF nodes).

    Returns:
        The values at the end and the number of steps taken.
    """
    steps = substeps(duration, max_dt)
    for dt in steps:
        values = step(values, torch.tensor([dt], dtype=values.dtype, device=values.device))
        if after is not None:
            values = after(values)
    return values, len(steps)
