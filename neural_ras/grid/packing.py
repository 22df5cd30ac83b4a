"""Values packed with their spatial gradients, frame by frame: ``(F, *shape, 1 + n)`` (channel 0 ``V``,
channel ``1 + d`` ``dV/dx_d``), by second-order central differences (second-order one-sided at
non-periodic edges, wrapped on periodic dims); the per-frame packer is compiled where that pays back
(:mod:`neural_ras.grid.compilation`)."""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable
from typing import Any

import torch
from torch import Tensor

from neural_ras.domain import Grid
from neural_ras.grid import compilation

_PACKERS: dict[tuple[Grid, torch.dtype, str], Callable[[Tensor], Tensor] | None] = {}
"""Compiled per-frame packers by grid, dtype and device (None: compiling failed, use the eager path)."""


def _with_gradient(values: Tensor, grid: Grid) -> Tensor:
    """Functional core of :func:`pack_with_gradient` (any number of leading batch dims)."""
    lead = values.ndim - grid.ndim
    channels = [values]
    for d in range(grid.ndim):
        axis, size, half = lead + d, grid.shape[d], 0.5 / grid.spacings[d]
        if grid.is_periodic(d):
            channels.append((values.roll(-1, axis) - values.roll(1, axis)) * half)
            continue
        if size == 2:
            channels.append(((values.narrow(axis, 1, 1) - values.narrow(axis, 0, 1)) * (2 * half)).expand_as(values))
            continue
        v = [values.narrow(axis, k, 1) for k in (0, 1, 2, size - 3, size - 2, size - 1)]
        inner = (values.narrow(axis, 2, size - 2) - values.narrow(axis, 0, size - 2)) * half
        low = (4 * v[1] - 3 * v[0] - v[2]) * half
        high = (3 * v[5] - 4 * v[4] + v[3]) * half
        channels.append(torch.cat([low, inner, high], dim=axis))
    return torch.stack(channels, dim=-1)


def _pack_graph(grid: Grid, like: Tensor) -> str:
    """The packer's key in the persistent cache index."""
    return compilation.graph_key("pack", grid.lo, grid.hi, grid.shape, grid.periodic_dims, str(like.dtype),
                                 str(like.device))


def _compiled_packer(grid: Grid, like: Tensor) -> tuple[Callable[[Tensor], Tensor] | None, float]:
    """The compiled per-frame packer of ``grid`` (None when compiling failed) and the seconds compiling took now."""
    key = (grid, like.dtype, str(like.device))
    if key in _PACKERS:
        return _PACKERS[key], 0.0
    graph = _pack_graph(grid, like)
    cache = compilation.cache_state(graph)
    start = time.perf_counter()
    try:
        with compilation.one_shot_inductor():
            fn = torch.compile(compilation.fresh_function(lambda frame: _with_gradient(frame, grid)), dynamic=False)
            fn(like.clone())
    except Exception as err:  # no compiler / unsupported backend: the eager path gives the same numbers
        warnings.warn(f"compiling the gradient packer failed ({type(err).__name__}: {err}); using eager", stacklevel=3)
        fn = None
    seconds = time.perf_counter() - start
    if fn is not None:
        compilation.record_compile(graph, seconds, cache)
    _PACKERS[key] = fn
    return fn, seconds


def _pack_pays_back(grid: Grid, like: Tensor, frames: int) -> bool:
    """Whether compiling the packer pays back over ``frames`` frames (:func:`neural_ras.grid.compilation.pays_back`)."""
    key = (grid, like.dtype, str(like.device))
    if key in _PACKERS:
        return _PACKERS[key] is not None
    graph = _pack_graph(grid, like)
    cache = compilation.cache_state(graph)
    eager, compiled = compilation.pack_costs(grid.num_nodes, 1 + grid.ndim)
    costs = compilation.CompileCosts(eager, compiled, compilation.pack_compile_seconds(cache), cache)
    return compilation.pays_back(costs, frames)


def pack_with_gradient(values: Tensor, grid: Grid, *, compile: bool | str = False) -> tuple[Tensor, dict[str, Any]]:
    """Node values ``(..., *shape)`` and their gradient in one tensor ``(..., *shape, 1 + n)``, and how it went.

    Channel 0 is ``V``, channel ``1 + d`` is ``dV/dx_d``: second-order central differences inside,
    second-order one-sided differences at non-periodic edges (first order when a dimension has only
    two nodes), wrapped central differences on periodic dims. Leading dims are batch (frames), packed
    one at a time (a whole batch at once is slower: its temporaries leave the caches). ``compile``:
    True, False or ``"auto"`` (compile the per-frame packer when that pays back for these frames).
    The report holds ``compiled``, ``compile_seconds`` and ``seconds`` (both included).
    """
    start = time.perf_counter()
    frames = values.reshape(-1, *grid.shape)
    wanted = compile is True or (compile == "auto" and _pack_pays_back(grid, frames[0], frames.shape[0]))
    packer, compile_seconds = _compiled_packer(grid, frames[0]) if wanted else (None, 0.0)
    pack = packer if packer is not None else (lambda frame: _with_gradient(frame, grid))
    packed = values.new_empty(frames.shape[0], *grid.shape, 1 + grid.ndim)
    for k in range(frames.shape[0]):
        packed[k] = pack(frames[k])
    report = {"compiled": packer is not None, "compile_seconds": compile_seconds,
              "seconds": time.perf_counter() - start}
    return packed.reshape(*values.shape, 1 + grid.ndim), report


def central_gradient(values: Tensor, grid: Grid) -> Tensor:
    """``dV/dx`` of node values ``(..., *shape)`` -> ``(..., *shape, n)`` (see :func:`pack_with_gradient`)."""
    return pack_with_gradient(values, grid)[0][..., 1:]
