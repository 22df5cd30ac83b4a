"""The solver's run loops: a finite horizon with stored frames, and a run to convergence.

Both integrate in time-to-go ``tau = -t`` with the shared fused stage (:mod:`neural_ras.grid.steps`), on the
runtime's intra-op threads (:class:`~neural_ras.runtime.Runtime`). A finite run knows its steps and decides before the
first whether compiling pays back; a converged run decides for one check interval, then again after each
interval with the steps it is expected to take from there (:func:`expected_steps`).
A run is *converged* once the change of its result (by default the sup-norm change of the non-frozen
values) over one check interval (``frame_dt``, at least ``MIN_CHECK_STEPS`` CFL steps and
``MIN_CHECK_TIME``), divided by that interval, falls below ``convergence_tol``; ``converged_at`` is the
time-to-go reached then.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

from neural_ras.domain import Grid
from neural_ras.dynamics import ControlAffineDynamics
from neural_ras.grid.settings import SolverSettings
from neural_ras.grid.steps import Integrator, integrator
from neural_ras.grid.time_integration import advance, substeps
from neural_ras.grid.value_function import GridValueFunction
from neural_ras.runtime import Runtime

MIN_CHECK_STEPS = 20
"""Converged kinds compare values at least this many CFL steps apart."""
MIN_CHECK_TIME = 1.0
"""... and at least this much time-to-go apart: ENO/WENO stencil switching leaves a bounded chatter that
over a few CFL steps alone reads as a rate of change above the default tolerance."""


def frame_taus(horizon: float, frame_dt: float) -> list[float]:
    """Time-to-go of the stored frames: ``0, frame_dt, ..., horizon`` (the last interval may be shorter)."""
    count = max(1, math.ceil(horizon / frame_dt - 1e-9))
    return [min(k * frame_dt, horizon) for k in range(count)] + [horizon]


def progress_bar(total: float, enabled: bool, desc: str) -> Any:
    """A tqdm bar over ``total`` seconds of time-to-go, or None when not ``enabled``."""
    if not enabled:
        return None
    from tqdm.auto import tqdm

    return tqdm(total=total, unit="sim_s", desc=desc, bar_format="{l_bar}{bar}| {n:.3f}/{total_fmt} [{elapsed}]")


def check_inputs(grid: Grid, dynamics: ControlAffineDynamics, fields_: Mapping[str, Tensor]) -> None:
    """Grid and dynamics agree; every named node field has the grid's shape and finite entries."""
    if grid.ndim != dynamics.state_dim:
        raise ValueError(f"grid has {grid.ndim} dimensions, the dynamics {dynamics.state_dim}")
    if tuple(grid.periodic_dims) != tuple(dynamics.periodic_dims):
        raise ValueError(
            f"grid periodic_dims {list(grid.periodic_dims)} differ from the dynamics' {list(dynamics.periodic_dims)}"
        )
    for name, values in fields_.items():
        if tuple(values.shape) != grid.shape:
            raise ValueError(f"{name} has shape {tuple(values.shape)}, expected the grid shape {grid.shape}")
        if not bool(torch.isfinite(values).all()):
            raise ValueError(f"{name} has non-finite entries")


def check_times(horizon: float | None, frame_dt: float) -> None:
    """``frame_dt`` (and ``horizon`` unless None) are finite numbers > 0."""
    if not (frame_dt > 0 and math.isfinite(frame_dt)):
        raise ValueError(f"frame_dt must be a finite number > 0, got {frame_dt!r}")
    if horizon is not None and not (horizon > 0 and math.isfinite(horizon)):
        raise ValueError(f"horizon must be a finite number > 0, got {horizon!r}")


def run_finite(
    dynamics: ControlAffineDynamics,
    grid: Grid,
    initial: Tensor,
    *,
    lower: Tensor | None,
    upper: Tensor | None,
    horizon: float,
    frame_dt: float,
    settings: SolverSettings,
    runtime: Runtime,
    kind: str,
    progress: bool,
    meta: Mapping[str, Any],
) -> GridValueFunction:
    """Integrate ``horizon`` of time-to-go from ``initial``, storing frames every ``frame_dt``; each step's
    result is clamped into ``[lower, upper]`` (None: unbounded on that side)."""
    start = time.perf_counter()
    integ = integrator(dynamics, grid, settings, lower=lower, upper=upper, runtime=runtime)
    taus = frame_taus(horizon, frame_dt)
    frames = [initial]
    values = initial
    steps = 0
    bar = progress_bar(horizon, progress, kind)
    with runtime.in_effect() as threads:
        integ.plan(sum(len(substeps(b - a, integ.max_dt)) for a, b in itertools.pairwise(taus)))
        for tau0, tau1 in itertools.pairwise(taus):
            values, n = advance(integ.step, values, tau1 - tau0, integ.max_dt)
            steps += n
            frames.append(values)
            if bar is not None:
                bar.update(tau1 - tau0)
    if bar is not None:
        bar.close()
    stacked = torch.stack(frames[::-1])
    times = -torch.tensor(taus[::-1], dtype=torch.float64)
    info = run_meta(meta, kind, settings, [integ], start=start, steps=steps, threads=threads)
    return value_function(grid, stacked, times, kind, info, settings, runtime, start=start)


def value_function(
    grid: Grid, frames: Tensor, times: Tensor, kind: str, info: dict[str, Any], settings: SolverSettings,
    runtime: Runtime, *, start: float,
) -> GridValueFunction:
    """The solved value of ``frames (F, *shape)`` at ``times (F,)``; its gradient packer compiles by the
    runtime's policy (on its threads), and ``meta`` gains the packing's ``pack_seconds`` (its compile in
    ``compile_seconds``) and the total ``seconds`` since ``start``."""
    with runtime.in_effect():
        vf = GridValueFunction(grid, frames, times, kind, info, settings.torch_dtype, settings.device,
                               runtime=runtime)
    pack = vf.pack_report
    vf.meta["compile_seconds"] += pack["compile_seconds"]
    vf.meta["pack_seconds"] = pack["seconds"] - pack["compile_seconds"]
    vf.meta["pack_compiled"] = pack["compiled"]
    vf.meta["seconds"] = time.perf_counter() - start
    return vf


def stationary_value(
    grid: Grid, values: Tensor, kind: str, info: dict[str, Any], settings: SolverSettings, runtime: Runtime, *,
    start: float,
) -> GridValueFunction:
    """A converged kind's value: one frame ``values (*shape)`` at ``t = 0`` (see :func:`value_function`)."""
    return value_function(grid, values.unsqueeze(0), torch.zeros(1), kind, info, settings, runtime, start=start)


@dataclass
class Converged:
    """The result of :func:`run_converged`: final values, whether and when (time-to-go) the run
    converged, its steps, its integrator, the frozen nodes (or None), the check interval used, the
    intra-op threads it ran on and the ``history`` of its checks: ``(time-to-go, rate of change)`` each."""

    values: Tensor
    converged: bool
    converged_at: float | None
    steps: int
    integ: Integrator
    frozen: Tensor | None
    check_interval: float
    threads: int
    history: list[tuple[float, float]]


ChangeMeasure = Callable[[Tensor, Tensor, Tensor | None], float]
"""``measure(new, old, frozen)``: how much a converged run's result moved over one check interval."""


def sup_change(new: Tensor, old: Tensor, frozen: Tensor | None) -> float:
    """Sup-norm change over the nodes that are not frozen (all nodes when ``frozen`` is None)."""
    change = (new - old).abs()
    if frozen is not None:
        change = change.masked_fill(frozen, 0.0)
    return float(change.max())


def min_change(new: Tensor, old: Tensor, frozen: Tensor | None) -> float:
    """Change of the minimum over the nodes that are not frozen (the R-CLVF offset pass's result)."""
    if frozen is None or not bool(frozen.any()):
        return abs(float(new.min()) - float(old.min()))
    if bool(frozen.all()):
        return 0.0
    return abs(float(new[~frozen].min()) - float(old[~frozen].min()))


def run_converged(
    dynamics: ControlAffineDynamics,
    grid: Grid,
    initial: Tensor,
    *,
    floor: Tensor,
    check_dt: float,
    settings: SolverSettings,
    runtime: Runtime,
    kind: str,
    progress: bool,
    gamma: float = 0.0,
    freezer: Freezer | None = None,
    measure: ChangeMeasure = sup_change,
) -> Converged:
    """Integrate from ``initial`` with ``V <- max(V, floor)`` after each step until ``measure`` of the
    change over a check interval, divided by the interval, is below the tolerance (frozen nodes never count).

    The interval is ``check_dt`` but at least ``MIN_CHECK_STEPS`` CFL steps and ``MIN_CHECK_TIME``: a
    bounded step-to-step chatter (ENO stencil switching at inflow edges) must not read as a large rate
    of change.
    """
    integ = integrator(dynamics, grid, settings, lower=floor, upper=None, runtime=runtime, gamma=gamma)
    check_dt = max(check_dt, MIN_CHECK_STEPS * integ.max_dt, MIN_CHECK_TIME)
    values = initial
    tau = 0.0
    steps = 0
    converged = False
    frozen = None
    bar = progress_bar(settings.max_horizon, progress, kind)
    rates: list[float] = []
    intervals: list[float] = []
    with runtime.in_effect() as threads:
        while tau < settings.max_horizon - 1e-12:
            interval = min(check_dt, settings.max_horizon - tau)
            per_interval = len(substeps(interval, integ.max_dt))
            left = math.ceil((settings.max_horizon - tau) / interval - 1e-9) * per_interval
            integ.plan(expected_steps(rates, settings.convergence_tol, per_interval, steps, left))
            new, n = advance(integ.step, values, interval, integ.max_dt, freezer)
            steps += n
            tau += interval
            if freezer is not None:
                frozen = freezer.frozen
            rates.append(measure(new, values, frozen) / interval)
            intervals.append(interval)
            values = new
            if bar is not None:
                bar.update(interval)
            if rates[-1] < settings.convergence_tol:
                converged = True
                break
    if bar is not None:
        bar.close()
    history = list(zip(itertools.accumulate(intervals), rates, strict=True))
    return Converged(values, converged, tau if converged else None, steps, integ, frozen, check_dt, threads, history)


def expected_steps(rates: Sequence[float], tol: float, per_interval: int, done: int, left: int) -> float:
    """The steps a converged run is expected to take from here (at most ``left``), for the compile decision.

    With the change rates of the intervals so far (``rates``, per unit time) falling, the intervals until
    the rate reaches ``tol`` at the last interval's rate of decay; otherwise as many steps again as
    ``done`` (at least one interval of ``per_interval`` steps), which compiles once the eager steps taken
    would have paid for the compile (at most twice the time of the better choice).
    """
    if len(rates) >= 2 and tol < rates[-1] < rates[-2]:
        intervals = math.log(rates[-1] / tol) / math.log(rates[-2] / rates[-1])
        return min(max(intervals, 1.0) * per_interval, left)
    return min(max(done, per_interval), left)


def run_meta(
    base: Mapping[str, Any],
    kind: str,
    settings: SolverSettings,
    integs: Sequence[Integrator],
    *,
    start: float,
    steps: int,
    threads: int,
    converged: bool | None = None,
    converged_at: float | None = None,
) -> dict[str, Any]:
    """A solved value's ``meta``: ``base`` (problem, name, ...) and how its runs (``integs``, the last one
    the value's own) went: ``seconds`` since ``start``, of which ``compile_seconds`` compiling and
    ``step_seconds`` the rest (steps, frames, checks), the intra-op ``threads`` and the compile decision."""
    integ = integs[-1]
    seconds = time.perf_counter() - start
    compile_seconds = sum(i.compile_seconds for i in integs)
    return {
        "problem": None,
        **base,
        "kind": kind,
        "scheme": integ.scheme,
        "rk_order": integ.order,
        "dissipation": settings.dissipation,
        "cfl": settings.cfl,
        "dtype": settings.dtype,
        "compiled": integ.compiled,
        "compile_decision": integ.decision,
        "threads": threads,
        "max_dt": integ.max_dt,
        "steps": steps,
        "seconds": seconds,
        "compile_seconds": compile_seconds,
        "step_seconds": seconds - compile_seconds,
        "converged": converged,
        "converged_at": converged_at,
    }


def as_field(values: Tensor, settings: SolverSettings) -> Tensor:
    """A node field in the settings' dtype and device."""
    return torch.as_tensor(values).to(dtype=settings.torch_dtype, device=settings.device)


class Freezer:
    """R-CLVF divergence handling after each step: nodes that ever reach ``cap`` stay frozen at it
    (the step itself already applied ``V <- max(V, h)``)."""

    def __init__(self, like: Tensor, cap: float) -> None:
        self.cap = cap
        self.frozen = torch.zeros_like(like, dtype=torch.bool)

    def __call__(self, values: Tensor) -> Tensor:
        self.frozen |= values >= self.cap
        return values.masked_fill(self.frozen, self.cap)
