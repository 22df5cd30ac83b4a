"""The node fields behind the held-step margins (:mod:`neural_ras.acs.held_step`): differences of node
fields, the max over the window a held step can reach (:func:`window_max`), and one frame's pooled fields
(:class:`FrameFields`, one fused call per frame, compiled where that pays back as the grid solver's stage is).

A :class:`Geometry` holds what the fields depend on besides the node values: the spacings, which dims wrap
and the pooling window (``widths[d]`` nodes either side along dim ``d``).
"""

from __future__ import annotations

import itertools
import warnings
from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import Tensor

from neural_ras.grid import compilation
from neural_ras.runtime import Runtime

FIELD_NODE_S = (3e-6, 1.4e-6)
"""Seconds per grid node of one frame's fields of a 3-D grid: eager and compiled (BENCHMARKS.md)."""
FIELD_COMPILE_S: dict[str, float] = {"cold": 40.0, "warm": 5.0}
"""Seconds to compile the frame fields with an empty and a warm cache (plus ``IMPORT_S`` when first)."""


def padded(field: Tensor, dim: int, width: int, periodic: bool) -> Tensor:
    """``field`` with ``width`` nodes added at both ends of ``dim``: wrapped on a periodic dim, the edge
    value repeated past a non-periodic edge (slices and one concatenation, no gather)."""
    size = field.shape[dim]
    if periodic:
        reps, rest = divmod(width, size)
        tail, head = field.narrow(dim, size - rest, rest), field.narrow(dim, 0, rest)
        return torch.cat([tail, *[field] * (2 * reps + 1), head], dim)
    shape = list(field.shape)
    shape[dim] = width
    first, last = field.narrow(dim, 0, 1).expand(shape), field.narrow(dim, size - 1, 1).expand(shape)
    return torch.cat([first, field, last], dim)


def window_max(field: Tensor, dim: int, width: int, periodic: bool) -> Tensor:
    """Max of ``field`` over ``[-width, width]`` nodes along tensor dim ``dim`` (wrapped on a periodic
    dim, the edge value repeated past a non-periodic edge): windows of 1, 2, 4, ... nodes by doubling,
    then two overlapping ones, so ``log2(2 width + 1) + 1`` maxima instead of ``2 width``."""
    if width == 0:
        return field
    size = field.shape[dim]
    windows, span, need = padded(field, dim, width, periodic), 1, 2 * width + 1
    while 2 * span <= need:
        length = windows.shape[dim] - span
        windows = torch.maximum(windows.narrow(dim, 0, length), windows.narrow(dim, span, length))
        span *= 2
    if span == need:
        return windows.narrow(dim, 0, size)
    return torch.maximum(windows.narrow(dim, 0, size), windows.narrow(dim, need - span, size))


def shift(values: Tensor, dim: int, step: int, periodic: bool) -> Tensor:
    """``values`` moved by ``step`` (+1 or -1) nodes along ``dim`` (the edge value repeated at an edge)."""
    return padded(values, dim, 1, periodic).narrow(dim, 1 + step, values.shape[dim])


@dataclass(frozen=True)
class Geometry:
    """The grid's ``spacings``, its ``periodic`` flag per dim and the pooling ``widths`` (nodes either side)."""

    spacings: tuple[float, ...]
    periodic: tuple[bool, ...]
    widths: tuple[int, ...]

    @property
    def ndim(self) -> int:
        return len(self.spacings)

    def pool(self, channels: Tensor) -> Tensor:
        """Max-pool ``(c, *shape)`` node channels over the window."""
        for d in range(self.ndim):
            channels = window_max(channels, d + 1, self.widths[d], self.periodic[d])
        return channels

    def slopes(self, field: Tensor) -> Tensor:
        """``(n, *shape)``: the largest ``|cell difference|`` of a node field ``(*shape)`` along each dim."""
        out = []
        for d in range(self.ndim):
            ahead = (shift(field, d, 1, self.periodic[d]) - field).abs() / self.spacings[d]
            behind = (field - shift(field, d, -1, self.periodic[d])).abs() / self.spacings[d]
            out.append(torch.maximum(ahead, behind))
        return torch.stack(out)

    def mixed(self, values: Tensor, i: int, j: int) -> Tensor:
        """``|mixed central difference|`` of ``V`` along dims ``i``, ``j`` at every node."""
        pi, pj = self.periodic[i], self.periodic[j]
        plus, minus = shift(values, i, 1, pi), shift(values, i, -1, pi)
        corners = shift(plus, j, 1, pj) - shift(plus, j, -1, pj) - shift(minus, j, 1, pj) + shift(minus, j, -1, pj)
        return corners.abs() / (4 * self.spacings[i] * self.spacings[j])


def frame_fields(geometry: Geometry, current: Tensor, following: Tensor, after: Tensor, dt: Tensor,
                 dt_next: Tensor, alpha: Tensor) -> Tensor:
    """One frame's pooled fields ``(4, *shape)``: ``first`` ``sum_i c_i alpha_i h_i / 2``, ``second`` the
    second-order part, the largest rise of ``T = dV/dt`` into the next interval and ``sum_i |D_i V| alpha_i +
    |T|`` (for ``w_sup``).

    ``current``, ``following``, ``after``: frames ``k``, ``k + 1``, ``k + 2`` packed with their gradients
    ``(*shape, 1 + n)``; ``dt``, ``dt_next`` (0-d) the intervals ``k -> k + 1`` and ``k + 1 -> k + 2``. The last
    frames pass themselves as the missing ones with an interval of 1 (their rates are then exactly 0).
    ``alpha`` ``(n, *shape)``: the pooled speed bound."""
    n = geometry.ndim
    values, grad = current[..., 0], current[..., 1:].movedim(-1, 0)
    rate = (following[..., 0] - values) / dt
    grad_rate = (following[..., 1:].movedim(-1, 0) - grad).abs() / dt
    rate_next = (after[..., 0] - following[..., 0]) / dt_next
    convex, slope = [], []
    for d in range(n):
        ahead, behind = shift(values, d, 1, geometry.periodic[d]), shift(values, d, -1, geometry.periodic[d])
        convex.append(((ahead - 2 * values + behind) / geometry.spacings[d] ** 2).clamp_min(0))
        slope.append(torch.maximum((ahead - values).abs(), (values - behind).abs()) / geometry.spacings[d])
    pairs = list(itertools.combinations(range(n), 2))
    speed = (torch.stack(slope) * alpha).sum(0) + rate.abs()
    channels = [*convex, *geometry.slopes(rate), *grad_rate, *(geometry.mixed(values, i, j) for i, j in pairs),
                (rate_next - rate).clamp_min(0), speed]
    pooled = geometry.pool(torch.stack(channels))  # one pass over every channel
    c, rate_slopes, grad_rates, mixed = pooled[:n], pooled[n:2 * n], pooled[2 * n:3 * n], pooled[3 * n:-2]
    spacing = torch.tensor(geometry.spacings, dtype=values.dtype, device=values.device).reshape(-1, *[1] * n)
    first = 0.5 * (c * alpha * spacing).sum(0)
    second = 0.5 * (c * alpha**2).sum(0) + 0.5 * ((rate_slopes + grad_rates) * alpha).sum(0)
    for (i, j), pooled_mixed in zip(pairs, mixed):
        second = second + pooled_mixed * alpha[i] * alpha[j]
    return torch.cat([first.unsqueeze(0), second.unsqueeze(0), pooled[-2:]])


class FrameFields:
    """:func:`frame_fields` of one geometry as one call, compiled first where ``runtime.compile`` asks for it
    (True, or ``"auto"`` when compiling pays back over ``frames`` frames of ``nodes`` nodes; a failed compile
    falls back to eager, which gives the same fields up to rounding).
    """

    def __init__(self, geometry: Geometry, like: Tensor, alpha: Tensor, frames: int, runtime: Runtime) -> None:
        self.geometry = geometry
        nodes = like[..., 0].numel()
        self._fn: Callable[..., Tensor] | None = None
        self._threads: set[int] = set()
        self._graph = compilation.graph_key("held_step_fields", geometry, tuple(like.shape), str(like.dtype),
                                            str(like.device))
        self._runtime = runtime
        if runtime.compile is True or (runtime.compile == "auto" and self._pays_back(nodes, frames)):
            self._compile(like, alpha)

    def _pays_back(self, nodes: int, frames: int) -> bool:
        cache = compilation.cache_state(self._graph, self._runtime)
        costs = compilation.CompileCosts(FIELD_NODE_S[0] * nodes, FIELD_NODE_S[1] * nodes,
                                         compilation.import_seconds() + FIELD_COMPILE_S[cache], cache)
        return compilation.pays_back(costs, frames)

    def _compile(self, like: Tensor, alpha: Tensor) -> None:
        geometry, one = self.geometry, like.new_ones(())
        done = compilation.compile_graph(
            self._graph, lambda: torch.compile(compilation.fresh_function(
                lambda *args: frame_fields(geometry, *args)), dynamic=False),
            (like, like.clone(), like.clone(), one, one.clone(), alpha), self._runtime)
        if done.fn is None:  # the eager fields serve
            warnings.warn(f"compiling the held-step fields failed ({type(done.error).__name__}: {done.error}); "
                          "using eager", stacklevel=3)
            return
        self._fn = done.fn
        self._threads.add(torch.get_num_threads())

    def __call__(self, current: Tensor, following: Tensor, after: Tensor, dt: Tensor, dt_next: Tensor,
                 alpha: Tensor) -> Tensor:
        """:func:`frame_fields` (compiled for torch's current thread count, else eager)."""
        if self._fn is not None and torch.get_num_threads() in self._threads:
            return self._fn(current, following, after, dt, dt_next, alpha)
        return frame_fields(self.geometry, current, following, after, dt, dt_next, alpha)
