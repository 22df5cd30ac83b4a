"""The grid's cells as a proof sees them: corner reductions, per-cell gradient ranges and windows.

A cell is the box between ``2^n`` neighbouring nodes; along a periodic dimension the last cell wraps to
node 0, so there are ``shape_d`` cells there and ``shape_d - 1`` along any other. Node fields are
``(*grid.shape)``, cell fields ``(*cell_shape)``. The multilinear interpolant of a node field is, on one
cell, a convex combination of its corners, so its least and greatest values on the cell are the corners'
(:meth:`CellGrid.corner_min`, :meth:`CellGrid.corner_max`), and its partial derivative along ``d`` lies
between the least and greatest of the cell's ``2^(n-1)`` edge differences along ``d`` over ``h_d``
(:meth:`CellGrid.gradient_ranges`). A cell's *window* of radius ``r`` is the cell with the ``r_d`` cells on
either side along each dim (the box ``[lo - r h, hi + r h]``); :meth:`CellGrid.window` reduces over it,
with ``fill`` beyond a non-periodic face.
"""

from __future__ import annotations

import functools
import itertools
from collections.abc import Callable

import torch
from torch import Tensor

from neural_ras.domain import Grid
from neural_ras.sets import Ball, Box, ImplicitSet, Intersection

Reduce = Callable[[Tensor, Tensor], Tensor]


class CellGrid:
    """The cells of ``grid`` (module docstring)."""

    def __init__(self, grid: Grid) -> None:
        self.grid = grid
        self.ndim = grid.ndim
        self.shape = tuple(s if grid.is_periodic(d) else s - 1 for d, s in enumerate(grid.shape))
        self.spacings = grid.spacings

    def padded(self, nodes: Tensor) -> Tensor:
        """``nodes`` ``(*grid.shape)`` with node 0 appended along every periodic dim (the wrapped cell's far
        corners): ``(*[c + 1 for c in shape])``."""
        for d in self.grid.periodic_dims:
            nodes = torch.cat([nodes, nodes.narrow(d, 0, 1)], dim=d)
        return nodes

    def _corners(self, nodes: Tensor, reduce: Reduce) -> Tensor:
        out = self.padded(nodes)
        for d in range(self.ndim):
            out = reduce(out.narrow(d, 0, self.shape[d]), out.narrow(d, 1, self.shape[d]))
        return out

    def corner_min(self, nodes: Tensor) -> Tensor:
        """The least corner value of every cell: ``(*shape)``."""
        return self._corners(nodes, torch.minimum)

    def corner_max(self, nodes: Tensor) -> Tensor:
        """The greatest corner value of every cell: ``(*shape)``."""
        return self._corners(nodes, torch.maximum)

    def corner_values(self, nodes: Tensor) -> Tensor:
        """Every cell's ``2^n`` corner values ``(C, 2^n)`` (``C`` cells, flat), corner ``b`` the one at ``lo + b h``
        with ``b`` the bits of :func:`corner_bits`, in order."""
        padded = self.padded(nodes)
        columns = []
        for bits in corner_bits(self.ndim).to(torch.int64).tolist():
            part = padded
            for d, bit in enumerate(bits):
                part = part.narrow(d, bit, self.shape[d])
            columns.append(part.reshape(-1))
        return torch.stack(columns, -1)

    def gradient_ranges(self, nodes: Tensor) -> tuple[Tensor, Tensor]:
        """``(lo, hi)`` ``(*shape, n)``: bounds of the interpolant's ``dV/dx_d`` on every cell (the least and
        greatest edge difference along ``d`` over ``h_d``)."""
        padded = self.padded(nodes)
        los, his = [], []
        for d in range(self.ndim):
            edges = (padded.narrow(d, 1, self.shape[d]) - padded.narrow(d, 0, self.shape[d])) / self.spacings[d]
            lo, hi = edges, edges
            for e in range(self.ndim):
                if e != d:
                    lo = torch.minimum(lo.narrow(e, 0, self.shape[e]), lo.narrow(e, 1, self.shape[e]))
                    hi = torch.maximum(hi.narrow(e, 0, self.shape[e]), hi.narrow(e, 1, self.shape[e]))
            los.append(lo)
            his.append(hi)
        return torch.stack(los, -1), torch.stack(his, -1)

    def window(self, cells: Tensor, reduce: Reduce, fill: float, radius: tuple[int, ...]) -> Tensor:
        """``cells`` ``(*shape, ...)`` reduced over every cell's window of ``radius`` cells along each dim
        (module docstring); ``fill`` stands for the cells beyond a non-periodic face."""
        out = cells
        for d in range(self.ndim):
            for _ in range(radius[d]):
                if self.grid.is_periodic(d):
                    before, after = out.roll(1, d), out.roll(-1, d)
                else:
                    pad = torch.full_like(out.narrow(d, 0, 1), fill)
                    before = torch.cat([pad, out.narrow(d, 0, self.shape[d] - 1)], d)
                    after = torch.cat([out.narrow(d, 1, self.shape[d] - 1), pad], d)
                out = reduce(reduce(before, out), after)
        return out

    def index_axes(self, dtype: torch.dtype = torch.float64) -> list[Tensor]:
        """Every cell's index along each dim, broadcast: ``n`` tensors ``(*shape)``."""
        axes = [torch.arange(c, dtype=dtype) for c in self.shape]
        return list(torch.meshgrid(*axes, indexing="ij"))

    def boxes(self, radius: tuple[int, ...]) -> tuple[Tensor, Tensor]:
        """``(lo, hi)`` ``(*shape, n)``: every cell grown by ``radius`` cells along each dim (``radius`` zeros:
        the cell itself)."""
        idx = self.index_axes()
        lo = torch.stack([self.grid.lo[d] + (idx[d] - radius[d]) * self.spacings[d] for d in range(self.ndim)], -1)
        hi = torch.stack([self.grid.lo[d] + (idx[d] + 1 + radius[d]) * self.spacings[d] for d in range(self.ndim)], -1)
        return lo, hi

    def cell_of(self, states: Tensor) -> Tensor:
        """The flat index of the cell holding each state ``(N, n)`` -> ``(N,)`` (``-1`` off the grid); a state
        on a face goes to the cell above it, except on the grid's last face."""
        flat = torch.zeros(states.shape[0], dtype=torch.int64)
        off = torch.zeros(states.shape[0], dtype=torch.bool)
        for d in range(self.ndim):
            pos = (states[:, d] - self.grid.lo[d]) / self.spacings[d]
            if self.grid.is_periodic(d):
                idx = torch.floor(pos).to(torch.int64) % self.shape[d]
            else:
                off |= (pos < 0) | (pos > self.shape[d]) | torch.isnan(pos)
                idx = torch.floor(pos).clamp(0, self.shape[d] - 1).to(torch.int64)
            flat = flat * self.shape[d] + idx
        return torch.where(off, torch.full_like(flat, -1), flat)


@functools.cache
def corner_bits(ndim: int) -> Tensor:
    """``(2^n, n)`` float64: the corners of the unit cube, the last dim's bit the fastest (one tensor per
    ``ndim``, shared: read it, do not write it)."""
    return torch.tensor(list(itertools.product((0, 1), repeat=ndim)), dtype=torch.float64).reshape(-1, ndim)


def multilinear(local: Tensor, corners: Tensor) -> Tensor:
    """The multilinear polynomial with ``corners`` ``(R, 2^n)`` (:func:`corner_bits` order) at the unit cube's
    vertices, at the points ``local`` ``(R, P, n)`` in the cube's coordinates (outside it: the same polynomial
    extended): ``(R, P)``, by linear interpolation along one dim after another."""
    values = corners.unsqueeze(1)
    for d in range(local.shape[-1] - 1, -1, -1):  # the last dim's bit is the fastest: its pairs are adjacent
        low, high = values[..., 0::2], values[..., 1::2]
        values = low + (high - low) * local[..., d:d + 1]
    return values[..., 0]


def multilinear_grid(corners: Tensor, axes: Tensor) -> Tensor:
    """The multilinear polynomial with ``corners`` ``(R, 2^n)`` (:func:`corner_bits` order) on the product grid of
    ``axes`` ``(R, n, m)`` (``m`` coordinates per dim, in the cube's units): ``(R, m, ..., m)``, entry ``[r, k_0,
    ..., k_{n-1}]`` at ``(axes[r, 0, k_0], ..., axes[r, n-1, k_{n-1}])``, by interpolation along one dim after
    another (``m^n`` points for about ``m^n`` products)."""
    rows, n, m = axes.shape
    values = corners.reshape(rows, *([2] * n))
    for d in range(n):
        low, high = values.select(d + 1, 0).unsqueeze(d + 1), values.select(d + 1, 1).unsqueeze(d + 1)
        values = low + (high - low) * axes[:, d].reshape(rows, *([1] * d), m, *([1] * (n - d - 1)))
    return values


def is_convex(shape: ImplicitSet) -> bool:
    """Whether ``shape``'s function is convex (balls, boxes and their intersections): its greatest value on a
    cell is then a corner's."""
    if isinstance(shape, (Ball, Box)):
        return True
    if isinstance(shape, Intersection):
        return all(is_convex(part) for part in shape.sets)
    return False


def clear_of(shape: ImplicitSet, lo: Tensor, hi: Tensor) -> Tensor:
    """``(...)`` bool: the boxes ``[lo, hi]`` ``(..., n)`` lie outside ``shape`` (``phi > 0`` on the whole box).
    ``phi`` is a 1-Lipschitz signed distance in the Euclidean norm of its dims (balls, cylinders, boxes and
    their unions, intersections and complements are), so its least value on a box is at least its value at
    the centre minus the half diagonal over those dims."""
    dims = list(shape.dims())
    centre = 0.5 * (lo + hi)
    half = 0.5 * (hi - lo)[..., dims]
    return shape.signed_distance(centre) - torch.linalg.vector_norm(half, dim=-1) > 0


def reduce_along(values: Tensor, dim: int, index: Tensor, reduce: Callable[..., Tensor]) -> Tensor:
    """``values`` with ``dim`` replaced by ``index`` ``(k, span)``'s rows: entry ``i`` along ``dim`` is ``reduce``
    (``torch.amin``, ``torch.amax``, ``torch.all``, ... with a ``dim``) over the entries ``index[i]``."""
    picked = values.index_select(dim, index.reshape(-1))
    return reduce(picked.reshape(*values.shape[:dim], *index.shape, *values.shape[dim + 1:]), dim=dim + 1)


def overlapped(values: Tensor, source: CellGrid, target: CellGrid, reduce: Callable[..., Tensor]) -> Tensor:
    """``(*target.shape)``: ``values`` ``(*source.shape)`` on the cells of ``source`` reduced (as in
    :func:`reduce_along`) over the source cells each cell of ``target`` overlaps (both refinements of one grid),
    one dim after another (a box of cells along every dim)."""
    out = values
    for d in range(source.ndim):
        count, wanted = source.shape[d], target.shape[d]
        cell = torch.arange(wanted)
        first, last = cell * count // wanted, -(-(cell + 1) * count // wanted) - 1
        span = int((last - first).max()) + 1
        out = reduce_along(out, d, torch.minimum(first.unsqueeze(-1) + torch.arange(span), last.unsqueeze(-1)),
                           reduce)
    return out


def refined_nodes(grid: Grid, nodes: Tensor, factor: int) -> Tensor:
    """``nodes`` ``(*grid.shape)`` at the nodes of ``grid.refined(factor)``: the multilinear interpolant restricted to
    a sub-cell is multilinear, so the refined nodes' interpolant is the same function (up to rounding)."""
    if factor == 1:
        return nodes
    weights = torch.arange(factor, dtype=nodes.dtype, device=nodes.device) / factor
    out = nodes
    for d in range(grid.ndim):
        moved = out.movedim(d, -1)
        if grid.is_periodic(d):
            lo, hi = moved, moved.roll(-1, -1)
        else:
            lo, hi = moved[..., :-1], moved[..., 1:]
        fine = (lo.unsqueeze(-1) * (1 - weights) + hi.unsqueeze(-1) * weights).flatten(-2)
        if not grid.is_periodic(d):
            fine = torch.cat([fine, moved[..., -1:]], -1)
        out = fine.movedim(-1, d)
    return out
