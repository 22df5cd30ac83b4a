"""Paper-style RAS figures (Figs. 2-5): the RAS set (accepted candidates, green), targets (blue,
black, ...) and obstacles (red) as solid outlines, each target's reach set and the avoid set as
dashed contours, ``I_M`` (magenta), the SRCIS ``{V_gamma <= 0}`` when ``a > 0`` (black dotted) and
the named trajectories (black stars for success, red for failure, pentagram at the start).

1-D: candidates along the axis. 2-D: the plane. 3-D and more: a 3-D scatter of the RAS set over x1-x3
(4-D and more: projected over the dims beyond) and the x1-x2 projection (a point of the projection is in
the set for some x3, x4, ...). Every function takes
``ax=None`` and returns what it drew; nothing calls ``plt.show()``.
"""

from __future__ import annotations

from collections.abc import Mapping

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from neural_ras.domain import Grid
from neural_ras.plotting.values import OBSTACLE_COLOR, draw_set_outline, plane_states, project_plane
from neural_ras.problem import Problem
from neural_ras.propagation import RASResult, Reason
from neural_ras.value import ValueFunction

TARGET_COLORS = ("tab:blue", "black", "tab:purple", "tab:orange")
RAS_COLOR = "tab:green"
IM_COLOR = "magenta"


def _value_plane(vf: ValueFunction, t: float, grid: Grid, project: bool) -> np.ndarray:
    """Values on the x1-x2 nodes of ``grid`` (min over x3, x4, ... when ``project``; else the plane with the
    other dims at 0, :func:`~neural_ras.plotting.values.plane_states`)."""
    if grid.ndim >= 3 and project:
        states = grid.states().reshape(-1, grid.ndim)
        return project_plane(vf.value(states, t).reshape(grid.shape).numpy())
    _, _, states = plane_states(grid, None)
    return vf.value(states.reshape(-1, grid.ndim), t).reshape(grid.shape[:2]).numpy()


def draw_value_contours(
    problem: Problem, values: Mapping[str, ValueFunction], grid: Grid, ax: Axes, im_level: float | None = None
) -> list:
    """Reach sets (dashed, target colours), the forever avoid set (red dashed), ``I_M`` and the SRCIS."""
    xx, yy, _ = plane_states(grid, None)
    project = grid.ndim >= 3
    artists = []
    for i in range(1, problem.num_targets + 1):
        vf = values.get(f"reach_{i}")
        if vf is not None:
            v = _value_plane(vf, -problem.reach_horizon(i), grid, project)
            color = TARGET_COLORS[(i - 1) % len(TARGET_COLORS)]
            artists.append(_contour(ax, xx, yy, v, 0.0, color, "--"))
    if "avoid_forever" in values:
        v = _value_plane(values["avoid_forever"], 0.0, grid, project=False)
        artists.append(_contour(ax, xx, yy, v, 0.0, OBSTACLE_COLOR, "--"))
    rclvf = values.get("rclvf")
    if rclvf is not None:
        v = _value_plane(rclvf, 0.0, grid, project)
        if im_level is not None:
            artists.append(_contour(ax, xx, yy, v, im_level, IM_COLOR, "-"))
        if float(rclvf.meta.get("a", 0.0)) > 0:
            artists.append(_contour(ax, xx, yy, v, 0.0, "black", ":"))
    return [a for a in artists if a is not None]


def _contour(ax: Axes, xx, yy, v: np.ndarray, level: float, color: str, style: str):
    masked = np.ma.masked_invalid(v)
    if masked.count() == 0 or not masked.min() <= level <= masked.max():
        return None
    return ax.contour(xx, yy, masked, levels=[level], colors=[color], linestyles=style, linewidths=1.2)


def draw_trajectories(result: RASResult, ax: Axes, dims: tuple[int, ...] = (0, 1)) -> list:
    """Named trajectories: stars along the path, a pentagram at the start; black success, red failure."""
    artists = []
    for name, tr in result.trajectories.items():
        color = "black" if tr.reason == Reason.ACCEPTED else "red"
        pts = tr.states.numpy()
        coords = [pts[:, d] for d in dims]
        artists += ax.plot(*coords, "*", color=color, ms=3, label=f"{name}: {tr.reason.name}")
        artists += ax.plot(*[c[:1] for c in coords], "p", color=color, ms=11, mec="white")
    return artists


def plot_ras_plane(
    problem: Problem,
    result: RASResult,
    candidates: Grid,
    values: Mapping[str, ValueFunction] | None = None,
    ax: Axes | None = None,
) -> Axes:
    """The RAS set in the x1-x2 plane (for 3-D and more, the projection over x3, x4, ...)."""
    ax = ax or plt.figure(figsize=(5.5, 5)).add_subplot()
    accepted = result.accepted.reshape(candidates.shape).numpy()
    if candidates.ndim >= 3:
        accepted = accepted.any(axis=tuple(range(2, candidates.ndim)))
    xx, yy, _ = plane_states(candidates, None)
    if accepted.any():
        ax.contourf(xx, yy, accepted.astype(float), levels=[0.5, 1.5], colors=[RAS_COLOR], alpha=0.45)
    for i, s in enumerate(problem.targets):
        draw_set_outline(s, problem.grid, ax, TARGET_COLORS[i % len(TARGET_COLORS)], linewidths=1.5)
    for s in [*problem.obstacles, *([problem.forever_obstacle] if problem.forever_obstacle else [])]:
        draw_set_outline(s, problem.grid, ax, OBSTACLE_COLOR, linewidths=1.5)
    if values is not None:
        draw_value_contours(problem, values, candidates, ax, result.im_level)
    draw_trajectories(result, ax)
    ax.set_xlim(candidates.lo[0], candidates.hi[0])
    ax.set_ylim(candidates.lo[1], candidates.hi[1])
    ax.set_aspect("equal")
    ax.set_xlabel("x1")
    ax.set_ylabel("x2")
    if result.trajectories:
        ax.legend(loc="lower left", fontsize=7)
    return ax


def plot_ras_1d(problem: Problem, result: RASResult, ax: Axes | None = None) -> Axes:
    """A 1-D RAS set: accepted candidates on the axis, targets shaded, trajectories over time."""
    ax = ax or plt.figure(figsize=(6, 3.5)).add_subplot()
    x = result.states[:, 0].numpy()
    ax.scatter(x, np.zeros_like(x), c=np.where(result.accepted.numpy(), RAS_COLOR, "lightgrey"), s=6)
    axis = problem.grid.axis(0)
    for i, s in enumerate(problem.targets):
        inside = s.contains(axis.unsqueeze(-1)).numpy()
        ax.fill_between(axis.numpy(), -0.1, 0.1, where=inside, color=TARGET_COLORS[i % len(TARGET_COLORS)], alpha=0.2)
    for name, tr in result.trajectories.items():
        color = "black" if tr.reason == Reason.ACCEPTED else "red"
        ax.plot(tr.states[:, 0].numpy(), tr.times.numpy(), "*", color=color, ms=3, label=f"{name}: {tr.reason.name}")
    ax.set_xlabel("x")
    ax.set_ylabel("time along trajectories")
    return ax


def ras_figure(
    problem: Problem,
    result: RASResult,
    candidates: Grid,
    values: Mapping[str, ValueFunction] | None = None,
    title: str | None = None,
) -> Figure:
    """The paper-style figure of a RAS result (1-D, 2-D, or 3-D and more: a scatter over x1-x3 and the x1-x2
    projection)."""
    if candidates.num_nodes != result.accepted.numel():
        raise ValueError(f"the result has {result.accepted.numel()} candidates, the grid {candidates.num_nodes}")
    if candidates.ndim == 1:
        fig = plt.figure(figsize=(6, 3.5))
        plot_ras_1d(problem, result, fig.add_subplot())
    elif candidates.ndim == 2:
        fig = plt.figure(figsize=(5.5, 5.2))
        plot_ras_plane(problem, result, candidates, values, fig.add_subplot())
    else:
        fig = plt.figure(figsize=(11, 5))
        ax3 = fig.add_subplot(1, 2, 1, projection="3d")
        pts = result.states[result.accepted].numpy()
        if pts.shape[0] > 4000:
            pts = pts[np.random.default_rng(0).choice(pts.shape[0], 4000, replace=False)]
        ax3.scatter(pts[:, 0], pts[:, 1], pts[:, 2], s=1, c=RAS_COLOR, alpha=0.3)
        draw_trajectories(result, ax3, dims=(0, 1, 2))
        ax3.set_xlabel("x1")
        ax3.set_ylabel("x2")
        ax3.set_zlabel("x3")
        if candidates.ndim > 3:
            ax3.set_title(f"projected over {', '.join(f'x{d + 1}' for d in range(3, candidates.ndim))}", fontsize=9)
        plot_ras_plane(problem, result, candidates, values, fig.add_subplot(1, 2, 2))
    counts = result.reason_counts()
    fig.suptitle(
        title
        or f"{problem.name}: {counts['ACCEPTED']} of {result.accepted.numel()} accepted, {result.iterations} iterations"
    )
    fig.tight_layout()
    return fig
