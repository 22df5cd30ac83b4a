"""TVD Runge-Kutta time stepping (Shu & Osher 1988) in time-to-go ``tau``, CFL limited.

Every Shu-Osher stage has the form ``V_s+1 = a V_0 + (1 - a) (V_s + dt L(V_s))``; a *stage function*
``stage(v0, vs, a, b_dt)`` returns ``a v0 + (1 - a) vs + b_dt L(vs)`` with ``b_dt = (1 - a) dt``, so
the solver can fuse derivatives, Hamiltonian and the stage combination into one compiled call.
``a`` and ``b_dt`` are 0-d tensors (changing them never triggers a recompilation).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch
from torch import Tensor

StageFunction = Callable[[Tensor, Tensor, Tensor, Tensor], Tensor]
PostProcess = Callable[[Tensor], Tensor]

RK_STAGE_WEIGHTS: dict[int, tuple[float, ...]] = {
    1: (0.0,),
    2: (0.0, 0.5),
    3: (0.0, 0.75, 1.0 / 3.0),
}
"""The ``a`` of each stage for TVD-RK1 (forward Euler), TVD-RK2 (Heun) and TVD-RK3."""


def check_rk_order(order: int) -> int:
    """Validate a TVD-RK order (1, 2 or 3)."""
    if order not in RK_STAGE_WEIGHTS:
        raise ValueError(f"rk_order must be one of {sorted(RK_STAGE_WEIGHTS)}, got {order!r}")
    return order


class RungeKutta:
    """One TVD-RK step of a given order built on a stage function.

    Args:
        stage: the fused stage function (see the module docstring).
        order: 1, 2 or 3.
        like: a tensor whose dtype/device the 0-d stage coefficients use.
    """

    def __init__(self, stage: StageFunction, order: int, like: Tensor) -> None:
        self.stage = stage
        self.order = check_rk_order(order)
        self._weights = [
            (torch.tensor(a, dtype=like.dtype, device=like.device), 1.0 - a) for a in RK_STAGE_WEIGHTS[order]
        ]
        self._like = like

    def step(self, values: Tensor, dt: float) -> Tensor:
        """Advance ``values`` by ``dt`` of time-to-go."""
        current = values
        for a, b in self._weights:
            b_dt = torch.tensor(b * dt, dtype=self._like.dtype, device=self._like.device)
            current = self.stage(values, current, a, b_dt)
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
    rk: RungeKutta,
    values: Tensor,
    duration: float,
    max_dt: float,
    postprocess: PostProcess | None = None,
) -> tuple[Tensor, int]:
    """Integrate ``duration`` of time-to-go, landing exactly on its end.

    ``postprocess`` (e.g. ``V -> min(V, r)``) is applied after every full RK step.

    Returns:
        The values at the end and the number of steps taken.
    """
    steps = substeps(duration, max_dt)
    for dt in steps:
        values = rk.step(values, dt)
        if postprocess is not None:
            values = postprocess(values)
    return values, len(steps)
