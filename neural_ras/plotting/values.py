"""Zero level sets of grid value functions over the problem's targets and obstacles.

1-D: the value curve. 2-D: contours in the plane. 3-D and more: the projection onto the first two dims
(``min`` over the others, so a point of the projection is in the set for *some* heading, speed, ...) and
slices at a few values of the last dim (4-D and more: each slice still ``min`` over the dims between).
"""

from __future__ import annotations

from collections.abc import Sequence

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


Rest = float | Sequence[float | None] | None
"""The values of dims ``2..n-1`` on an x1-x2 plane: a number fixes dim 2 (the others at their default), a
sequence fixes dims 2, 3, ... in order (a None or a missing entry: the default), None: every default. A
dim's default is 0 clamped into the grid's range."""


def rest_values(grid: Grid, rest: Rest) -> list[float]:
    """The ``grid.ndim - 2`` values the dims beyond the first two take on a plane (:data:`Rest`)."""
    given = [rest] if isinstance(rest, (int, float)) else list(rest or [])
    if len(given) > grid.ndim - 2:
        raise ValueError(f"{len(given)} values {given} for the {grid.ndim - 2} dims beyond x1, x2 "
                         f"of a {grid.ndim}-D grid")
    given += [None] * (grid.ndim - 2 - len(given))
    return [min(max(0.0, grid.lo[d]), grid.hi[d]) if v is None else float(v) for d, v in enumerate(given, start=2)]


def plane_states(grid: Grid, third: Rest) -> tuple[np.ndarray, np.ndarray, torch.Tensor]:
    """Meshes ``(shape[0], shape[1])`` of the first two dims and the matching states
    ``(shape[0], shape[1], n)`` (dims 2.. fixed at ``third``, :data:`Rest`: default 0)."""
    x, y = (grid.axis(d).numpy() for d in (0, 1))
    xx, yy = np.meshgrid(x, y, indexing="ij")
    cols = [torch.from_numpy(xx), torch.from_numpy(yy)]
    cols += [torch.full_like(cols[0], v) for v in rest_values(grid, third)]
    return xx, yy, torch.stack(cols, dim=-1)


def project_plane(values: np.ndarray) -> np.ndarray:
    """``min`` of node values ``(s0, s1, ...)`` over every dim beyond the first two -> ``(s0, s1)`` (NaN where
    every value is NaN): a point of the projection is in a sublevel set for *some* value of the other dims."""
    if values.ndim <= 2:
        return values
    return np.fmin.reduce(values.reshape(*values.shape[:2], -1), axis=2)


def draw_set_outline(s: ImplicitSet, grid: Grid, ax: Axes, color: str, third: Rest = None, **kwargs):
    """Draw the boundary ``phi = 0`` of a set in the first two dims of ``grid``; returns the contour set."""
    xx, yy, states = plane_states(grid, third)
    phi = s.signed_distance(states).numpy()
    if phi.min() > 0 or phi.max() < 0:
        return None
    return ax.contour(xx, yy, phi, levels=[0.0], colors=[color], **kwargs)


def draw_problem_sets(problem: Problem, ax: Axes, third: Rest = None) -> list:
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
                     third: Rest = None):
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
    """A figure of node values ``(*grid.shape)``: curve (1-D), plane (2-D), projection + slices (3-D and more:
    the projection onto x1-x2, then slices at four values of the last dim, ``min`` over the dims between)."""
    v = values.detach().to("cpu", torch.float64).numpy()
    if grid.ndim == 1:
        fig = plt.figure(figsize=(6, 3.5))
        plot_value_1d(v, grid, problem, kind, fig.add_subplot())
    elif grid.ndim == 2:
        fig = plt.figure(figsize=(5.5, 5))
        plot_value_plane(v, grid, problem, kind, fig.add_subplot())
    else:
        last = grid.ndim - 1
        size = grid.shape[last]
        slices = sorted({0, size // 4, size // 2, (3 * size) // 4} if grid.is_periodic(last)
                        else {0, size // 3, (2 * size) // 3, size - 1})
        fig, axes = plt.subplots(1, 1 + len(slices), figsize=(4 * (1 + len(slices)), 4.2))
        plot_value_plane(project_plane(v), grid, problem, kind, axes[0])
        axes[0].set_title(f"projection (min over {', '.join(f'x{d + 1}' for d in range(2, grid.ndim))})")
        between = ", ".join(f"x{d + 1}" for d in range(2, last))
        axis = grid.axis(last).numpy()
        for ax, k in zip(axes[1:], slices):
            third = [None] * (last - 2) + [float(axis[k])]
            plot_value_plane(project_plane(np.take(v, k, axis=last)), grid, problem, kind, ax, third=third)
            ax.set_title(f"x{last + 1} = {axis[k]:.2f}" + (f" (min over {between})" if between else ""))
    fig.suptitle(title)
    fig.tight_layout()
    return fig
