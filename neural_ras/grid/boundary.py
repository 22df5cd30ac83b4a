"""Ghost cells for the grid solver's stencils, and a warning for sets that touch the domain edge.

Periodic dimensions wrap. Non-periodic dimensions extrapolate linearly *away from zero*: the
``k``-th ghost beyond an edge value ``e`` with inner neighbour ``i`` is ``e + k sign(e) |e - i|``
(hj_reachability's ``extrapolate_away_from_zero``, helperOC's ``addGhostExtrapolate``). Ghost values
therefore never have a smaller magnitude than the edge value and never cross the zero level, so the
boundary cannot invent reachable (``V <= 0``) states that the interior does not have.
"""

from __future__ import annotations

import warnings

import torch
from torch import Tensor

from neural_ras.domain import Grid


def pad(values: Tensor, dim: int, width: int, periodic: bool) -> Tensor:
    """Add ``width`` ghost cells on both sides of tensor dimension ``dim``.

    Args:
        values: node values ``(..., N, ...)`` with ``N >= 2`` along ``dim``.
        dim: the tensor dimension to pad (negative indices allowed).
        width: number of ghost cells per side (``>= 0``; ``<= N`` when periodic).
        periodic: wrap instead of extrapolating.

    Returns:
        ``(..., N + 2 width, ...)``.
    """
    if width == 0:
        return values
    size = values.shape[dim]
    if periodic:
        if width > size:
            raise ValueError(f"cannot wrap {width} ghost cells around a periodic dimension of {size} nodes")
        return torch.cat([values.narrow(dim, size - width, width), values, values.narrow(dim, 0, width)], dim=dim)
    if size < 2:
        raise ValueError(f"extrapolation needs >= 2 nodes along dim {dim}, got {size}")
    first, second = values.narrow(dim, 0, 1), values.narrow(dim, 1, 1)
    last, before_last = values.narrow(dim, size - 1, 1), values.narrow(dim, size - 2, 1)
    step_lo = torch.sign(first) * (first - second).abs()
    step_hi = torch.sign(last) * (last - before_last).abs()
    low = [first + k * step_lo for k in range(width, 0, -1)]
    high = [last + k * step_hi for k in range(1, width + 1)]
    return torch.cat([*low, values, *high], dim=dim)


def warn_if_touches_edge(inside_values: Tensor, grid: Grid, name: str) -> bool:
    """Warn when the set ``{inside_values <= 0}`` reaches a non-periodic face of the domain.

    A target or obstacle that touches the edge means the computed value there depends on the
    ghost-cell extrapolation rather than on the dynamics, so results near that edge are suspect.

    Args:
        inside_values: ``(*grid.shape)``, ``<= 0`` exactly on the set (a target's ``r``, an obstacle's ``-c``).
        grid: the grid the values live on.
        name: how the warning names the set (e.g. ``"target 1"``).

    Returns:
        True when a warning was issued.
    """
    if tuple(inside_values.shape) != grid.shape:
        raise ValueError(f"{name}: values of shape {tuple(inside_values.shape)} do not match the grid {grid.shape}")
    touched = []
    for d in range(grid.ndim):
        if grid.is_periodic(d):
            continue
        for side, index, coord in (("low", 0, grid.lo[d]), ("high", grid.shape[d] - 1, grid.hi[d])):
            if bool((inside_values.select(d, index) <= 0).any()):
                touched.append(f"dim {d} {side} edge (x{d} = {coord:g})")
    if touched:
        warnings.warn(
            f"{name} touches the domain edge at {', '.join(touched)}; values there rely on boundary "
            "extrapolation, enlarge the grid",
            stacklevel=2,
        )
    return bool(touched)
