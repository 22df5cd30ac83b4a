"""Figures of a network against its grid reference: level sets overlaid and error maps.

Columns are value-time slices (1-D and 2-D grids) or, for 3-D grids, slices of the third dim at
the earliest value time; the top row overlays ``{V = level}`` of the network (solid) on the grid's
(dashed), the bottom row maps ``V_neural - V_grid`` (red: the network is higher, i.e. more
conservative; blue: lower, optimistic). Nothing here calls ``plt.show()``.
"""

from __future__ import annotations

import math

import matplotlib.pyplot as plt
import numpy as np
import torch
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from torch import Tensor

from neural_ras.domain import Grid
from neural_ras.metrics import GridReference
from neural_ras.plotting.neural import plot_neural_vs_grid

MAX_COLUMNS = 5


def plot_error_map(grid: Grid, error: Tensor, ax: Axes | None = None, limit: float | None = None) -> Axes:
    """``V_neural - V_grid`` on a 1-D or 2-D grid (``grid.shape``; NaN/inf left blank); returns the axes."""
    if ax is None:
        _, ax = plt.subplots(figsize=(5, 4.5))
    err = error.detach().to(torch.float64).cpu().numpy()
    finite = np.isfinite(err)
    if limit is None:
        limit = float(np.abs(err[finite]).max()) if finite.any() else 1.0
    limit = limit if limit > 0 else 1.0
    if grid.ndim == 1:
        ax.plot(grid.axis(0).numpy(), np.where(finite, err, np.nan), "C3-")
        ax.axhline(0.0, color="k", lw=0.6)
        ax.set_xlabel("x")
        ax.set_ylabel("V_neural - V_grid")
        return ax
    x, y = (a.numpy() for a in grid.axes()[:2])
    mesh = ax.pcolormesh(x, y, np.ma.masked_invalid(err).T, cmap="RdBu_r", vmin=-limit, vmax=limit, shading="auto")
    ax.figure.colorbar(mesh, ax=ax, shrink=0.8)
    ax.set_xlabel("x1")
    ax.set_ylabel("x2")
    ax.set_aspect("equal")
    return ax


def _columns(reference: GridReference) -> list[tuple[int, int | None, str]]:
    """``(slice index, index along the third dim or None, label)`` per column."""
    grid = reference.grid
    if grid.ndim == 3:
        n3 = grid.shape[2]
        picks = sorted({n3 // 4, n3 // 2, (3 * n3) // 4})
        third = grid.axis(2)
        return [(0, k, f"t={reference.times[0]:g}, x3={float(third[k]):.2f}") for k in picks]
    count = len(reference.times)
    picks = sorted({round(i * (count - 1) / (MAX_COLUMNS - 1)) for i in range(MAX_COLUMNS)}) if count > 1 else [0]
    return [(k, None, f"t={reference.times[k]:g}") for k in picks]


def verification_figure(reference: GridReference, neural: Tensor, title: str) -> Figure:
    """The overlay and error-map figure of ``neural`` (``(S, *grid.shape)``) against ``reference``."""
    grid = reference.grid
    if grid.ndim not in (1, 2, 3):
        raise ValueError(f"verification figures draw 1-D to 3-D grids, got {grid.ndim}-D")
    if tuple(neural.shape) != tuple(reference.values.shape):
        raise ValueError(
            f"neural values {tuple(neural.shape)} do not match the reference {tuple(reference.values.shape)}"
        )
    columns = _columns(reference)
    fig, axes = plt.subplots(2, len(columns), figsize=(4.2 * len(columns), 7.6), squeeze=False)
    errors = neural.to(torch.float64) - reference.values.to(torch.float64)
    if reference.mask is not None:  # the nodes the error metrics leave out (an R-CLVF above its cap) stay blank
        errors = torch.where(reference.mask.to(errors.device), errors, torch.full_like(errors, math.nan))
    finite = errors[torch.isfinite(errors)]
    limit = float(finite.abs().max()) if finite.numel() else 1.0
    plane = Grid(grid.lo[:2], grid.hi[:2], grid.shape[:2], tuple(d for d in grid.periodic_dims if d < 2))
    for col, (k, third, label) in enumerate(columns):
        plot_neural_vs_grid(grid, neural[k], reference.values[k], reference.level, ax=axes[0, col], title=label,
                            slice_index=third)
        err = errors[k] if third is None else errors[k][..., third]
        plot_error_map(grid if third is None else plane, err, ax=axes[1, col], limit=limit)
        axes[1, col].set_title(f"V_neural - V_grid, {label}")
    fig.suptitle(f"{title} (level {reference.level:.3g})")
    fig.tight_layout()
    return fig


def plot_ras_overlap(candidates: Grid, grid_accepted: Tensor, certified: Tensor, ax: Axes | None = None) -> Axes:
    """The certified (neural + grid check) RAS set against the grid-only one on the candidate grid.

    ``grid_accepted``, ``certified``: ``(N,)`` bool masks in ``candidates.states()`` order. Colours:
    green both, orange grid only, blue certified only. 3-D and larger candidate grids are projected onto the
    first two dims (a cell is coloured when *some* heading, speed, ... is accepted). Returns the axes.
    """
    from matplotlib.colors import ListedColormap

    if candidates.ndim < 2:
        raise ValueError(f"plot_ras_overlap draws candidate grids of 2 or more dims, got {candidates.ndim}-D")
    if ax is None:
        _, ax = plt.subplots(figsize=(5, 4.5))
    g = grid_accepted.bool().cpu().reshape(candidates.shape)
    c = certified.bool().cpu().reshape(candidates.shape)
    if candidates.ndim >= 3:
        beyond = tuple(range(2, candidates.ndim))
        g, c = g.any(dim=beyond), c.any(dim=beyond)
    category = np.where((g & c).numpy(), 3, np.where(g.numpy(), 1, np.where(c.numpy(), 2, 0))).astype(float)
    colors = ListedColormap(["white", "tab:orange", "tab:blue", "tab:green"])
    x, y = (candidates.axis(d).numpy() for d in (0, 1))
    ax.pcolormesh(x, y, category.T, cmap=colors, vmin=-0.5, vmax=3.5, shading="auto")
    for color, label in (("tab:green", "both"), ("tab:orange", "grid only"), ("tab:blue", "certified only")):
        ax.plot([], [], "s", color=color, label=label)
    ax.legend(loc="lower left", fontsize=8)
    ax.set_xlabel("x1")
    ax.set_ylabel("x2")
    ax.set_aspect("equal")
    return ax
