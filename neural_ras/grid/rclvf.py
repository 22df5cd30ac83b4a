"""The robust control Lyapunov-value function (R-CLVF) on a grid, and its offset ``a``.

``V_tau = H + gamma V``, ``V <- max(V, h)`` from ``V = h`` with ``h = ||x - p|| - a``, run until
converged; values reaching ``divergence_cap`` are frozen there and count as outside ``D_gamma``
(the region of exponential stabilizability).

When the problem leaves it open, ``a`` is computed in two parts (:func:`rclvf_offset`):

* ``a_raw = min V_0``, the minimum over the grid of the ``gamma = 0`` value of ``l`` (0 for a
  stabilizable POI). That pass freezes nodes at ``divergence_cap`` like the R-CLVF pass (outside
  ``|x| > 1`` the cart runs away and its values grow without bound) and is *converged* once the
  minimum over the unfrozen nodes stops moving: elsewhere the ``gamma = 0`` values may creep on for
  a long time (nodes approaching the cap from below, extrapolated edges) without changing ``a``.
* ``a = a_raw + offset_margin`` (``SolverSettings.offset_margin``; default ``OFFSET_MARGIN_CELLS = 2``
  grid cells of ``l``, see :func:`field_resolution`). With ``a`` exactly ``min V_0`` the robust
  invariant set inside ``{l <= a}`` is marginal: numerical dissipation lifts the values there above
  ``h`` by ``O(dx)``, after which ``+gamma V`` makes them grow until the cap, so ``D_gamma`` comes out
  empty or the run never converges. Two cells of allowance covers that ``O(dx)`` lift on the paper's
  double integrators and the cart and vanishes with the grid spacing.
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Mapping
from typing import Any

import torch
from torch import Tensor

from neural_ras.domain import Grid
from neural_ras.dynamics import ControlAffineDynamics
from neural_ras.grid.runs import (
    Converged,
    Freezer,
    as_field,
    check_inputs,
    check_times,
    min_change,
    run_converged,
    run_meta,
    stationary_value,
)
from neural_ras.grid.settings import SolverSettings
from neural_ras.grid.value_function import GridValueFunction
from neural_ras.runtime import DEFAULT_RUNTIME, Runtime

OFFSET_MARGIN_CELLS = 2.0
"""Default R-CLVF offset allowance, in grid cells of ``l`` (see :func:`solve_rclvf`)."""


def field_resolution(values: Tensor) -> float:
    """The largest change of a field between neighbouring nodes along any grid dimension: for
    ``l = ||x - p||`` over ``norm_dims`` this is (at most, and nearly) the largest spacing among them."""
    steps = [float(torch.diff(values, dim=d).abs().max()) for d in range(values.ndim) if values.shape[d] > 1]
    return max(steps, default=0.0)


def rclvf_offset(
    dynamics: ControlAffineDynamics,
    grid: Grid,
    dist: Tensor,
    *,
    frame_dt: float,
    settings: SolverSettings,
    runtime: Runtime = DEFAULT_RUNTIME,
    progress: bool = False,
) -> tuple[float, float, float, dict[str, Any], Converged]:
    """The offset ``a = a_raw + margin`` of the R-CLVF of ``l`` = ``dist`` (node field ``(*shape)``).

    ``a_raw = min V_0`` is the minimum over the unfrozen nodes of the ``gamma = 0`` value of ``l``, run
    until that minimum stops moving (:func:`neural_ras.grid.runs.min_change`). Returns ``(a, a_raw,
    margin, offset_pass, run)`` with ``offset_pass`` the pass's report for ``meta`` and ``run`` the pass.
    """
    start = time.perf_counter()
    freezer = Freezer(dist, float(settings.divergence_cap))
    first = run_converged(
        dynamics,
        grid,
        dist,
        floor=dist,
        check_dt=frame_dt,
        settings=settings,
        runtime=runtime,
        kind="rclvf_offset",
        progress=progress,
        freezer=freezer,
        measure=min_change,
    )
    unfrozen = first.values[~freezer.frozen]
    a_raw = max(float(unfrozen.min()) if unfrozen.numel() else float(settings.divergence_cap), 0.0)
    margin = settings.offset_margin
    if margin is None:
        margin = OFFSET_MARGIN_CELLS * field_resolution(dist)
    if not first.converged:
        warnings.warn(
            f"R-CLVF offset pass (gamma = 0) did not converge within max_horizon {settings.max_horizon}: "
            f"a_raw = {a_raw:.4g} is the minimum reached (numerical dissipation on closed orbits, e.g. the "
            "Dubins car on a coarse grid, keeps lifting it); consider a finer grid or problem.rclvf_offset",
            stacklevel=3,
        )
    offset_pass = {
        "computed": True,
        "converged": first.converged,
        "converged_at": first.converged_at,
        "outside_count": int(freezer.frozen.sum()),
        "seconds": time.perf_counter() - start,
        "compile_seconds": first.integ.compile_seconds,
    }
    return a_raw + float(margin), a_raw, float(margin), offset_pass, first


def solve_rclvf(
    dynamics: ControlAffineDynamics,
    grid: Grid,
    distance_values: Tensor,
    *,
    gamma: float,
    frame_dt: float,
    settings: SolverSettings,
    runtime: Runtime = DEFAULT_RUNTIME,
    offset: float | None = None,
    progress: bool = False,
    meta: Mapping[str, Any] | None = None,
) -> GridValueFunction:
    """The R-CLVF ``V_gamma`` of ``h = l - a`` with ``l = ||x - p||`` (over the chosen dims).

    Args:
        distance_values: ``l`` on the grid ``(*shape)``.
        gamma: the decay rate ``> 0``.
        frame_dt: the check interval of the convergence test.
        offset: ``a`` exactly (no margin added); None computes it (module docstring, :func:`rclvf_offset`).

    Returns:
        One frame at ``t = 0``; values at ``settings.divergence_cap`` are outside ``D_gamma``. ``meta``
        holds ``gamma``, ``a``, ``a_raw`` and ``offset_margin`` (None when ``offset`` was given),
        ``divergence_cap``, ``outside_count`` and ``offset_pass`` (how ``a`` was found).
    """
    check_times(None, frame_dt)
    check_inputs(grid, dynamics, {"distance_values": distance_values})
    if not (gamma > 0 and math.isfinite(gamma)):
        raise ValueError(f"gamma must be a finite number > 0, got {gamma!r}")
    if offset is not None and not (offset >= 0 and math.isfinite(offset)):
        raise ValueError(f"offset a must be a finite number >= 0 or None, got {offset!r}")
    start = time.perf_counter()
    dist = as_field(distance_values, settings)
    cap = float(settings.divergence_cap)
    a_raw: float | None = None
    margin: float | None = None
    passes = []
    if offset is None:
        a, a_raw, margin, offset_pass, first = rclvf_offset(
            dynamics, grid, dist, frame_dt=frame_dt, settings=settings, runtime=runtime, progress=progress
        )
        passes.append(first.integ)
    else:
        a, offset_pass = float(offset), {"computed": False}
    h = dist - a
    freezer = Freezer(h, cap)
    run = run_converged(
        dynamics, grid, h, floor=h, check_dt=frame_dt, settings=settings, runtime=runtime, kind="rclvf",
        progress=progress,
        gamma=gamma, freezer=freezer,
    )
    outside = int(freezer.frozen.sum())
    if outside == h.numel():
        warnings.warn(
            f"R-CLVF: every node reached divergence_cap {cap} (D_gamma empty on this grid with a = {a:.4g}); "
            "the grid may be too coarse to hold a robust invariant set in {l <= a}: refine it or raise the offset",
            stacklevel=2,
        )
    extra = {
        "gamma": float(gamma),
        "a": a,
        "a_raw": a_raw,
        "offset_margin": margin,
        "divergence_cap": cap,
        "outside_count": outside,
        "offset_pass": offset_pass,
        "check_interval": run.check_interval,
    }
    info = run_meta(
        {**(meta or {}), **extra}, "rclvf", settings, [*passes, run.integ], start=start, steps=run.steps,
        threads=run.threads, converged=run.converged, converged_at=run.converged_at,
    )
    return stationary_value(grid, run.values, "rclvf", info, settings, runtime, start=start)
