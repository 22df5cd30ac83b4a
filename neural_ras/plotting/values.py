"""Zero level sets of grid value functions over the problem's targets and obstacles.

1-D: the value curve. 2-D: contours in the plane. 3-D: the projection onto the first two dims
(``min`` over the third, so a point of the projection is in the set for *some* heading) and slices
at a few values of the third dim.
"""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
import torch
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from neural_ras.domain import Grid
from neural_ras.problem import Problem
from neural_ras.sets import ImplicitSet

TARGET_COLOR = "tab:blue"
OBSTACLE_COLOR = "tab:red"


def plane_states(grid: Grid, third: float | None) -> tuple[np.ndarray, np.ndarray, torch.Tensor]:
    """Meshes ``(shape[0], shape[1])`` of the first two dims and the matching states
    ``(shape[0], shape[1], n)`` (a 3rd dim fixed at ``third``, default 0)."""
    x, y = (grid.axis(d).numpy() for d in (0, 1))
    xx, yy = np.meshgrid(x, y, indexing="ij")
    cols = [torch.from_numpy(xx), torch.from_numpy(yy)]
    if grid.ndim == 3:
        cols.append(torch.full_like(cols[0], 0.0 if third is None else third))
    return xx, yy, torch.stack(cols, dim=-1)


def draw_set_outline(s: ImplicitSet, grid: Grid, ax: Axes, color: str, third: float | None = None, **kwargs):
    """Draw the boundary ``phi = 0`` of a set in the first two dims of ``grid``; returns the contour set."""
    xx, yy, states = plane_states(grid, third)
    phi = s.signed_distance(states).numpy()
    if phi.min() > 0 or phi.max() < 0:
        return None
    return ax.contour(xx, yy, phi, levels=[0.0], colors=[color], **kwargs)


def draw_problem_sets(problem: Problem, ax: Axes, third: float | None = None) -> list:
    """Targets (blue, solid) and obstacles (red, solid) of a 2-D/3-D problem in the x1-x2 plane."""
    artists = []
    for s in problem.targets:
        artists.append(draw_set_outline(s, problem.grid, ax, TARGET_COLOR, third, linewidths=1.5))
    obstacles = list(problem.obstacles) + ([problem.forever_obstacle] if problem.forever_obstacle else [])
    for s in obstacles:
        artists.append(draw_set_outline(s, problem.grid, ax, OBSTACLE_COLOR, third, linewidths=1.5))
    return [a for a in artists if a is not None]


def _levels(values: np.ndarray, kind: str) -> list[float]:
    """Contour levels: the zero level, plus a few sublevels of the R-CLVF (its zero set may be a point)."""
    if kind != "rclvf":
        return [0.0]
    finite = values[np.isfinite(values)]
    hi = float(np.quantile(finite, 0.5)) if finite.size else 1.0
    return sorted({0.0, *np.linspace(0.0, hi, 5)[1:].round(4).tolist()})


def plot_value_1d(values: np.ndarray, grid: Grid, problem: Problem, kind: str, ax: Axes | None = None) -> Axes:
    """Value curve over a 1-D grid with the target intervals shaded."""
    ax = ax or plt.figure(figsize=(6, 3.5)).add_subplot()
    x = grid.axis(0).numpy()
    ax.plot(x, values, color="k", label=kind)
    ax.axhline(0.0, color="grey", lw=0.8)
    states = grid.states()
    for s in problem.targets:
        ax.fill_between(x, 0, 1, where=s.contains(states).numpy(), color=TARGET_COLOR, alpha=0.2,
                        transform=ax.get_xaxis_transform())
    ax.set_xlabel("x")
    ax.set_ylabel("V")
    return ax


def plot_value_plane(values: np.ndarray, grid: Grid, problem: Problem, kind: str, ax: Axes | None = None,
                     third: float | None = None):
    """Zero level set (and R-CLVF sublevels) of 2-D node values ``(shape[0], shape[1])``."""
    ax = ax or plt.figure(figsize=(5, 5)).add_subplot()
    xx, yy, _ = plane_states(grid, third)
    levels = _levels(values, kind)
    masked = np.ma.masked_invalid(values)
    if masked.min() <= 0:
        ax.contourf(xx, yy, masked, levels=[masked.min() - 1.0, 0.0], colors=["tab:green"], alpha=0.25)
    cs = ax.contour(xx, yy, masked, levels=levels, colors="k", linestyles="--", linewidths=1.0)
    draw_problem_sets(problem, ax, third)
    ax.set_aspect("equal")
    ax.set_xlabel("x1")
    ax.set_ylabel("x2")
    return cs


def value_figure(values: torch.Tensor, grid: Grid, problem: Problem, kind: str, title: str) -> Figure:
    """A figure of node values ``(*grid.shape)``: curve (1-D), plane (2-D), projection + slices (3-D)."""
    v = values.detach().to("cpu", torch.float64).numpy()
    if grid.ndim == 1:
        fig = plt.figure(figsize=(6, 3.5))
        plot_value_1d(v, grid, problem, kind, fig.add_subplot())
    elif grid.ndim == 2:
        fig = plt.figure(figsize=(5.5, 5))
        plot_value_plane(v, grid, problem, kind, fig.add_subplot())
    elif grid.ndim == 3:
        slices = [0, grid.shape[2] // 4, grid.shape[2] // 2, (3 * grid.shape[2]) // 4]
        fig, axes = plt.subplots(1, 1 + len(slices), figsize=(4 * (1 + len(slices)), 4.2))
        plot_value_plane(v.min(axis=2), grid, problem, kind, axes[0])
        axes[0].set_title("projection (min over x3)")
        x3 = grid.axis(2).numpy()
        for ax, k in zip(axes[1:], slices):
            plot_value_plane(v[:, :, k], grid, problem, kind, ax, third=float(x3[k]))
            ax.set_title(f"x3 = {x3[k]:.2f}")
    else:
        raise ValueError(f"cannot draw a {grid.ndim}-D value function; expected 1, 2 or 3 dimensions")
    fig.suptitle(title)
    fig.tight_layout()
    return fig
