"""Values packed with their spatial gradients, frame by frame: ``(F, *shape, 1 + n)`` (channel 0 ``V``,
channel ``1 + d`` ``dV/dx_d``), by second-order central differences (second-order one-sided at
non-periodic edges, wrapped on periodic dims); the per-frame packer is compiled where that pays back
(:mod:`neural_ras.grid.compilation`)."""

from __future__ import annotations

import time
import warnings
from collections import OrderedDict
from collections.abc import Callable
from typing import Any

import torch
from torch import Tensor

from neural_ras.domain import Grid
from neural_ras.grid import compilation
from neural_ras.runtime import Runtime

NO_COMPILE = Runtime(compile=False)
"""The runtime of a packing that names none: eager (a one-off packing never pays a compile back)."""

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


PACKER_CACHE = 8
"""Compiled packers kept per process (by grid, dtype and device), the least recently used dropped first."""


class _Packer:
    """One grid's compiled per-frame packer (built at its first compile), the intra-op thread counts it was
    compiled for (dynamo guards on the count, so another count compiles again), and whether compiling
    failed (the eager path serves from then on)."""

    def __init__(self, grid: Grid, like: Tensor) -> None:
        self.grid = grid
        self.graph = compilation.graph_key("pack", grid.lo, grid.hi, grid.shape, grid.periodic_dims,
                                           str(like.dtype), str(like.device))
        self.fn: Callable[[Tensor], Tensor] | None = None
        self.threads: set[int] = set()
        self.failed = False

    def ready(self) -> bool:
        """Whether the compiled packer serves torch's current thread count without compiling again."""
        return self.fn is not None and torch.get_num_threads() in self.threads

    def compile(self, like: Tensor, runtime: Runtime) -> float:
        """Compile for the current thread count; the seconds it took (on a failure the packer stays eager)."""
        grid = self.grid
        done = compilation.compile_graph(
            self.graph, lambda: self.fn or torch.compile(
                compilation.fresh_function(lambda frame: _with_gradient(frame, grid)), dynamic=False),
            (like.clone(),), runtime)
        if done.fn is None:  # the eager path gives the same numbers
            warnings.warn(f"compiling the gradient packer failed ({type(done.error).__name__}: {done.error}); "
                          "using eager", stacklevel=4)
            self.failed = True
            return done.seconds
        self.fn = done.fn
        self.threads.add(torch.get_num_threads())
        return done.seconds


_PACKERS: OrderedDict[tuple[Grid, torch.dtype, str], _Packer] = OrderedDict()
"""The process's packers, at most :data:`PACKER_CACHE`."""


def _packer(grid: Grid, like: Tensor) -> _Packer:
    key = (grid, like.dtype, str(like.device))
    if key in _PACKERS:
        _PACKERS.move_to_end(key)
    else:
        _PACKERS[key] = _Packer(grid, like)
        while len(_PACKERS) > PACKER_CACHE:
            _PACKERS.popitem(last=False)
    return _PACKERS[key]


def _pays_back(packer: _Packer, grid: Grid, frames: int, runtime: Runtime) -> bool:
    """Whether compiling the packer for this thread count pays back over ``frames`` frames
    (:func:`neural_ras.grid.compilation.pays_back`)."""
    cache = compilation.cache_state(packer.graph, runtime)
    eager, compiled = compilation.pack_costs(grid.num_nodes, 1 + grid.ndim)
    costs = compilation.CompileCosts(eager, compiled, compilation.pack_compile_seconds(cache), cache)
    return compilation.pays_back(costs, frames)


class FramePacker:
    """Packs one frame at a time: node values ``(*shape)`` -> ``(*shape, 1 + n)`` (:func:`pack_with_gradient`'s
    channels), with the process's packer for the grid compiled first where ``runtime.compile`` asks for it (True,
    or ``"auto"`` when compiling pays back over ``frames`` frames at torch's current thread count).

    Attributes:
        report: ``compiled`` and ``compile_seconds`` (the compile done here, 0 when none).
    """

    def __init__(self, grid: Grid, like: Tensor, frames: int, runtime: Runtime = NO_COMPILE) -> None:
        self.grid = grid
        policy, compile_seconds = runtime.compile, 0.0
        packer = _packer(grid, like) if policy is not False else None
        wanted = packer is not None and not packer.failed and not packer.ready()
        if wanted and (policy is True or _pays_back(packer, grid, frames, runtime)):
            compile_seconds = packer.compile(like, runtime)
        self._packer = packer
        self.report: dict[str, Any] = {"compiled": self._compiled(), "compile_seconds": compile_seconds}

    def _compiled(self) -> bool:
        """Whether the compiled packer serves torch's current thread count (else the eager one does: a packer
        compiled for another count would compile again inside the call, unrecorded)."""
        return self._packer is not None and self._packer.ready()

    def __call__(self, frame: Tensor) -> Tensor:
        """``frame`` ``(*shape)`` packed with its gradient ``(*shape, 1 + n)``."""
        return self._packer.fn(frame) if self._compiled() else _with_gradient(frame, self.grid)


def pack_with_gradient(
    values: Tensor, grid: Grid, *, runtime: Runtime = NO_COMPILE
) -> tuple[Tensor, dict[str, Any]]:
    """Node values ``(..., *shape)`` and their gradient in one tensor ``(..., *shape, 1 + n)``, and how it went.

    Channel 0 is ``V``, channel ``1 + d`` is ``dV/dx_d``: second-order central differences inside,
    second-order one-sided differences at non-periodic edges (first order when a dimension has only
    two nodes), wrapped central differences on periodic dims. Leading dims are batch (frames), packed
    one at a time by a :class:`FramePacker` (a whole batch at once is slower: its temporaries leave the
    caches). The report holds ``compiled``, ``compile_seconds`` and ``seconds`` (both included).
    """
    start = time.perf_counter()
    frames = values.reshape(-1, *grid.shape)
    pack = FramePacker(grid, frames[0], frames.shape[0], runtime)
    packed = values.new_empty(frames.shape[0], *grid.shape, 1 + grid.ndim)
    for k in range(frames.shape[0]):
        packed[k] = pack(frames[k])
    report = {**pack.report, "seconds": time.perf_counter() - start}
    return packed.reshape(*values.shape, 1 + grid.ndim), report


def central_gradient(values: Tensor, grid: Grid) -> Tensor:
    """``dV/dx`` of node values ``(..., *shape)`` -> ``(..., *shape, n)`` (see :func:`pack_with_gradient`)."""
    return pack_with_gradient(values, grid)[0][..., 1:]
