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

Where the convergence is tested (``SolverSettings.rclvf_convergence``): a RAS run reads the R-CLVF only
on a band of its levels (:class:`ReadRegion`, :func:`read_band`): the stabilize phase from states ending the
last target (values up to the largest over that target) down to ``I_M = {V < l*}``, ``l*`` the smallest value
over the forever obstacle and the grid's edge; robust mode's finish target ``V - l* + m``, whose sign changes
only near ``l*``: the band ``l* <= V <= max(l*, max over the last target)``, with the nodes within
``READ_CELLS`` of it. (A closed-loop rollout past acceptance keeps the stabilize ACS inside ``I_M``, beyond
what the run certifies.) Deep inside the SRCIS the time-marching need not settle: on the Dubins car
(``paper_dubins_pi``, 113 x 113 x 51) the nodes with ``V < -0.2`` near the POI, whose optimal paths circle it,
keep oscillating with a period of about 2/3 s and an amplitude of a few 1e-3 (1e-3 to 5e-3 per second over
one-second intervals after 40 s of time-to-go), while on every level from 0 up the rate is below 1e-5; the
whole-grid test then never passes. With ``"read"`` the run stops once the band is converged and
``meta["convergence"]`` reports the nodes outside it and their largest rate at the stop.
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Mapping
from dataclasses import dataclass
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
    sup_change,
)
from neural_ras.grid.settings import SolverSettings
from neural_ras.grid.value_function import GridValueFunction
from neural_ras.runtime import DEFAULT_RUNTIME, Runtime

OFFSET_MARGIN_CELLS = 2.0
"""Default R-CLVF offset allowance, in grid cells of ``l`` (see :func:`solve_rclvf`)."""


READ_CELLS = 2
"""Nodes within this many cells of the read band count as read: a state's value interpolates the corners of its
cell (one cell) and a node's stored gradient is a central difference (one more)."""


@dataclass(frozen=True)
class ReadRegion:
    """Where a RAS run reads a problem's R-CLVF, as node masks ``(*shape)`` of the grid (:func:`read_band`).

    Attributes:
        start: the nodes a stabilize phase may start from (the last target, with a cell's allowance): the run
            reads values up to the largest one there.
        binding: the nodes ``I_M`` must not meet (the forever obstacle, the grid's non-periodic edge): ``I_M``'s
            level ``l*`` is the smallest value there (:func:`neural_ras.propagation.compute_im_level`).

    With a region the values outside the band may still be moving when the run stops (``meta`` says how
    many and how fast). ``I_M``'s level ``l*`` is the smallest value over ``binding``, inside the band,
    so the node that sets it is tested, and so is every node of the levels from ``I_M``'s boundary
    ``{V = l*}`` up to the largest over the last target: ``I_M`` and what a stabilize phase compares against
    are converged to the tolerance. An untested node would have to move by its distance to the band to change
    ``I_M``. Values above the band (far from the POI) and below it (inside the SRCIS) are the marching's state
    at the stop; a use that reads them (a neural reference compared on every node) should take
    ``region=None`` (``rclvf_convergence="grid"``).
    """

    start: Tensor
    binding: Tensor


def read_band(values: Tensor, frozen: Tensor, region: ReadRegion) -> tuple[float, float]:
    """The levels ``(lower, upper)`` a run reads of the R-CLVF ``values (*shape)`` (``frozen``: the nodes at the
    divergence cap, which bind no level), from ``I_M``'s boundary to the start of a stabilize phase:
    ``lower = l*``, the smallest value over ``region.binding`` (with no such node, the largest value, as for
    ``I_M``), and ``upper = max(l*, largest value over region.start)``. ``(inf, -inf)`` when every node is
    frozen."""
    finite = ~frozen
    if not bool(finite.any()):
        return math.inf, -math.inf
    binding = region.binding & finite
    level = float(values[binding].min()) if bool(binding.any()) else float(values[finite].max())
    start = region.start & finite
    upper = max(level, float(values[start].max())) if bool(start.any()) else level
    return level, upper


def dilate(mask: Tensor, cells: int, periodic_dims: tuple[int, ...]) -> Tensor:
    """The nodes of ``mask (*shape)`` and every node within ``cells`` nodes of one along each dim (a box of
    ``2 cells + 1`` nodes per dim, wrapped on ``periodic_dims``)."""
    out = mask
    for d in range(mask.ndim):
        grown = out.clone()
        for k in range(1, cells + 1):
            if d in periodic_dims:
                grown |= out.roll(k, d) | out.roll(-k, d)
            elif k < mask.shape[d]:
                size = mask.shape[d]
                grown.narrow(d, k, size - k).logical_or_(out.narrow(d, 0, size - k))
                grown.narrow(d, 0, size - k).logical_or_(out.narrow(d, k, size - k))
        out = grown
    return out


class ReadBandChange:
    """The change measure of a converged R-CLVF run on the nodes it reads: the sup-norm change over the unfrozen
    nodes within ``READ_CELLS`` of ``lower <= V <= upper`` (:func:`read_band` of the new values). Each call keeps
    what it saw for ``meta``: the band, the region's node count, the unfrozen nodes outside it and their largest
    change, and the largest change over every unfrozen node."""

    def __init__(self, region: ReadRegion, periodic_dims: tuple[int, ...]) -> None:
        self.region = region
        self.periodic_dims = periodic_dims
        self.band = (math.inf, -math.inf)
        self.nodes = 0
        self.outside_nodes = 0
        self.outside_change = 0.0
        self.changes: list[float] = []
        self.grid_changes: list[float] = []

    def __call__(self, new: Tensor, old: Tensor, frozen: Tensor | None) -> float:
        frozen = torch.zeros_like(new, dtype=torch.bool) if frozen is None else frozen
        self.band = read_band(new, frozen, self.region)
        lower, upper = self.band
        read = dilate((new >= lower) & (new <= upper) & ~frozen, READ_CELLS, self.periodic_dims) & ~frozen
        change = (new - old).abs().masked_fill(frozen, 0.0)
        outside = ~read & ~frozen
        self.nodes, self.outside_nodes = int(read.sum()), int(outside.sum())
        self.outside_change = float(change[outside].max()) if self.outside_nodes else 0.0
        self.grid_changes.append(float(change.max()))
        self.changes.append(float(change[read].max()) if self.nodes else 0.0)
        return self.changes[-1]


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
    region: ReadRegion | None = None,
    progress: bool = False,
    meta: Mapping[str, Any] | None = None,
) -> GridValueFunction:
    """The R-CLVF ``V_gamma`` of ``h = l - a`` with ``l = ||x - p||`` (over the chosen dims).

    Args:
        distance_values: ``l`` on the grid ``(*shape)``.
        gamma: the decay rate ``> 0``.
        frame_dt: the check interval of the convergence test.
        offset: ``a`` exactly (no margin added); None computes it (module docstring, :func:`rclvf_offset`).
        region: where a RAS run reads the value: the run is converged once the change rate on the nodes within
            ``READ_CELLS`` of the read band (:func:`read_band`) is below ``settings.convergence_tol``; None: on
            every node below the divergence cap. What that leaves unconverged: :class:`ReadRegion`.

    Returns:
        One frame at ``t = 0``; values at ``settings.divergence_cap`` are outside ``D_gamma``. ``meta``
        holds ``gamma``, ``a``, ``a_raw`` and ``offset_margin`` (None when ``offset`` was given),
        ``divergence_cap``, ``outside_count``, ``offset_pass`` (how ``a`` was found) and ``convergence``
        (:func:`_convergence_report`).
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
    measure = None if region is None else ReadBandChange(_region_on(region, grid, settings), grid.periodic_dims)
    run = run_converged(
        dynamics, grid, h, floor=h, check_dt=frame_dt, settings=settings, runtime=runtime, kind="rclvf",
        progress=progress, gamma=gamma, freezer=freezer, measure=sup_change if measure is None else measure,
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
        "convergence": _convergence_report(run, measure),
    }
    info = run_meta(
        {**(meta or {}), **extra}, "rclvf", settings, [*passes, run.integ], start=start, steps=run.steps,
        threads=run.threads, converged=run.converged, converged_at=run.converged_at,
    )
    return stationary_value(grid, run.values, "rclvf", info, settings, runtime, start=start)


def _region_on(region: ReadRegion, grid: Grid, settings: SolverSettings) -> ReadRegion:
    """``region`` checked against ``grid`` (bool node masks of its shape) on the settings' device."""
    for name in ("start", "binding"):
        mask = getattr(region, name)
        if mask.dtype != torch.bool or tuple(mask.shape) != grid.shape:
            raise ValueError(f"ReadRegion.{name} must be a bool node mask of the grid shape {grid.shape}, got "
                             f"{mask.dtype} of shape {tuple(mask.shape)}")
    return ReadRegion(region.start.to(settings.device), region.binding.to(settings.device))


def _convergence_report(run: Converged, measure: ReadBandChange | None) -> dict[str, Any]:
    """``meta["convergence"]`` of an R-CLVF run (:func:`solve_rclvf`): ``rule`` (``"read"`` with a region, else
    ``"grid"``), ``history`` (``[time-to-go, rate]`` of each check, the rate on the tested nodes) and, for
    ``"read"``, ``band`` (``[lower, upper]`` at the last check), ``cells``, ``nodes`` (tested),
    ``outside_nodes`` (unfrozen nodes not tested), ``outside_rate`` (their largest rate of change over the last
    interval) and ``grid_rate`` (the largest over every unfrozen node)."""
    history = [[tau, rate] for tau, rate in run.history]
    if measure is None:
        return {"rule": "grid", "history": history}
    taus = [0.0, *(tau for tau, _ in run.history)]
    last = taus[-1] - taus[-2] if len(taus) > 1 else 1.0
    lower, upper = measure.band
    return {
        "rule": "read",
        "history": history,
        "band": [lower if math.isfinite(lower) else None, upper if math.isfinite(upper) else None],
        "cells": READ_CELLS,
        "nodes": measure.nodes,
        "outside_nodes": measure.outside_nodes,
        "outside_rate": measure.outside_change / last,
        "grid_rate": (measure.grid_changes[-1] if measure.grid_changes else 0.0) / last,
    }
