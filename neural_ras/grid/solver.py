"""Grid Hamilton-Jacobi solver: the ground truth the rest of neural_ras is checked against.

All kinds live in the paper's value time ``t <= 0`` (terminal time 0) and are integrated backwards
as time-to-go ``tau = -t`` with ``V_tau = H(x, grad V)`` (``H = min_u max_d grad V . x'``; the
controller minimises, the disturbance maximises), upwind derivatives, Lax-Friedrichs dissipation and
TVD Runge-Kutta steps limited by the CFL number. After every full step:

* ``reach``: ``V <- min(V, r)`` from ``V = r`` (``V <= 0``: the target can be reached by the deadline);
  with ``at_deadline`` no ``min``: ``V <= 0`` where the state can be *in* the target at the deadline;
* ``avoid``: ``V <- max(V, c)`` from ``V = c`` (``V <= 0``: the obstacle can be avoided);
* ``avoid_forever``: the avoid VI run until converged;
* ``reach_avoid``: the paper's HJI-VI (eq. HJIPDE), ``V <- max(c, min(r, V))`` from ``max(r, c)``
  (``V <- max(c, V)`` with ``at_deadline``);
* ``rclvf``: :func:`neural_ras.grid.rclvf.solve_rclvf`.

The solver takes node fields (``r``, ``c``, ``l``) on a :class:`~neural_ras.domain.Grid` and knows
nothing of problems; :mod:`neural_ras.ground_truth` solves a problem's named values with it.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from typing import Any

import torch
from torch import Tensor

from neural_ras.domain import Grid
from neural_ras.dynamics import ControlAffineDynamics
from neural_ras.grid.runs import (
    as_field,
    check_inputs,
    check_times,
    run_converged,
    run_finite,
    run_meta,
    stationary_value,
)
from neural_ras.grid.settings import SolverSettings
from neural_ras.grid.value_function import GridValueFunction
from neural_ras.runtime import DEFAULT_RUNTIME, Runtime


def solve_reach_tube(
    dynamics: ControlAffineDynamics,
    grid: Grid,
    target_values: Tensor,
    *,
    horizon: float,
    frame_dt: float,
    settings: SolverSettings,
    runtime: Runtime = DEFAULT_RUNTIME,
    progress: bool = False,
    meta: Mapping[str, Any] | None = None,
    at_deadline: bool = False,
) -> GridValueFunction:
    """Reach tube ``V_r`` of ``{r <= 0}`` on ``[-horizon, 0]``: ``V(., 0) = r``, ``V <- min(V, r)``.

    Args:
        target_values: ``r`` on the grid ``(*shape)``, ``<= 0`` inside the target.
        horizon: ``T > 0``; frames every ``frame_dt`` (the first one shortened to land on ``-T``).
        meta: extra metadata merged into the result's ``meta`` (e.g. ``{"problem": name}``).
        at_deadline: the target at the deadline instead of at some time before it (no ``min`` with
            ``r``: the backward reachable set, whose value the optimal closed loop never raises, where
            the tube's rises once a state has passed through the target and must stay in it).
    """
    check_times(horizon, frame_dt)
    check_inputs(grid, dynamics, {"target_values": target_values})
    r = as_field(target_values, settings)
    return run_finite(
        dynamics, grid, r, lower=None, upper=None if at_deadline else r, horizon=horizon, frame_dt=frame_dt,
        settings=settings, runtime=runtime, kind="reach", progress=progress, meta=meta or {},
    )


def solve_avoid(
    dynamics: ControlAffineDynamics,
    grid: Grid,
    obstacle_values: Tensor,
    *,
    horizon: float,
    frame_dt: float,
    settings: SolverSettings,
    runtime: Runtime = DEFAULT_RUNTIME,
    progress: bool = False,
    meta: Mapping[str, Any] | None = None,
) -> GridValueFunction:
    """Finite-horizon avoid value ``V_a`` of ``{c >= 0}``: ``V(., 0) = c``, ``V <- max(V, c)``."""
    check_times(horizon, frame_dt)
    check_inputs(grid, dynamics, {"obstacle_values": obstacle_values})
    c = as_field(obstacle_values, settings)
    return run_finite(
        dynamics, grid, c, lower=c, upper=None, horizon=horizon, frame_dt=frame_dt, settings=settings,
        runtime=runtime, kind="avoid", progress=progress, meta=meta or {},
    )


def solve_reach_avoid(
    dynamics: ControlAffineDynamics,
    grid: Grid,
    target_values: Tensor,
    obstacle_values: Tensor,
    *,
    horizon: float,
    frame_dt: float,
    settings: SolverSettings,
    runtime: Runtime = DEFAULT_RUNTIME,
    progress: bool = False,
    meta: Mapping[str, Any] | None = None,
    at_deadline: bool = False,
) -> GridValueFunction:
    """The paper's reach-avoid HJI-VI: terminal ``max(r, c)``, ``V <- max(c, min(r, V))`` after each step
    (``V <- max(c, V)`` with ``at_deadline``: in the target at the deadline, see :func:`solve_reach_tube`)."""
    check_times(horizon, frame_dt)
    check_inputs(grid, dynamics, {"target_values": target_values, "obstacle_values": obstacle_values})
    r = as_field(target_values, settings)
    c = as_field(obstacle_values, settings)
    return run_finite(
        dynamics, grid, torch.maximum(r, c), lower=c, upper=None if at_deadline else r, horizon=horizon,
        frame_dt=frame_dt, settings=settings, runtime=runtime, kind="reach_avoid", progress=progress, meta=meta or {},
    )


def solve_avoid_forever(
    dynamics: ControlAffineDynamics,
    grid: Grid,
    obstacle_values: Tensor,
    *,
    frame_dt: float,
    settings: SolverSettings,
    runtime: Runtime = DEFAULT_RUNTIME,
    progress: bool = False,
    meta: Mapping[str, Any] | None = None,
) -> GridValueFunction:
    """Infinite-horizon avoid value: the avoid VI run until converged (``frame_dt`` is the check
    interval; at most ``settings.max_horizon``). One frame at ``t = 0``; ``meta`` says whether and
    when (time-to-go) it converged."""
    check_times(None, frame_dt)
    check_inputs(grid, dynamics, {"obstacle_values": obstacle_values})
    start = time.perf_counter()
    c = as_field(obstacle_values, settings)
    run = run_converged(
        dynamics, grid, c, floor=c, check_dt=frame_dt, settings=settings, runtime=runtime, kind="avoid_forever",
        progress=progress,
    )
    info = run_meta(
        {**(meta or {}), "check_interval": run.check_interval}, "avoid_forever", settings, [run.integ], start=start,
        steps=run.steps, threads=run.threads, converged=run.converged, converged_at=run.converged_at,
    )
    return stationary_value(grid, run.values, "avoid_forever", info, settings, runtime, start=start)
