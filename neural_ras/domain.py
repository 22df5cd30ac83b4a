"""Cartesian grids and multilinear interpolation on them.

A non-periodic dimension ``i`` has ``shape[i]`` nodes from ``lo[i]`` to ``hi[i]`` inclusive
(spacing ``(hi - lo) / (shape - 1)``). A periodic dimension has period ``hi - lo`` and excludes
the endpoint (spacing ``(hi - lo) / shape``), so ``hi`` is the same node as ``lo``.

Interpolation returns NaN for states outside ``[lo, hi]`` in any non-periodic dimension and wraps
periodic ones.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field

import torch
from torch import Tensor

from neural_ras.validation import check_numbers


@dataclass(frozen=True)
class Stencil:
    """Where ``N`` states sit in a grid: the ``2**n`` corner nodes of each state's cell and their
    multilinear weights (see :meth:`Grid.stencil`).

    Attributes:
        index: ``(2**n, N)`` flat node indices of each corner; bit ``d`` of corner ``k`` selects the
            upper node in dimension ``d``.
        weights: ``(2**n, N, 1)`` the weight of each corner (products over dims in order ``0..n-1``).
        outside: ``(N,)`` bool, states outside ``[lo, hi]`` in a non-periodic dimension.
    """

    index: Tensor
    weights: Tensor
    outside: Tensor


def _axis_entries(name: str, values: Sequence[float], integer: bool) -> Sequence[float]:
    """``values`` if it is a sequence of finite real numbers (integers when ``integer``; no bools)."""
    kind = numbers.Integral if integer else numbers.Real
    ok = isinstance(values, Sequence) and not isinstance(values, str)
    ok = ok and all(isinstance(v, kind) and not isinstance(v, bool) and math.isfinite(v) for v in values)
    if not ok:
        raise ValueError(f"grid {name} must be a list of {'integers' if integer else 'finite numbers'}, got {values!r}")
    return values


@dataclass(frozen=True)
class Grid:
    """Axis-aligned grid.

    Attributes:
        lo, hi: domain bounds, ``n`` entries, ``lo < hi``.
        shape: nodes per dimension (``>= 2``; ``>= 3`` for periodic dims).
        periodic_dims: indices of periodic dimensions.
    """

    lo: tuple[float, ...]
    hi: tuple[float, ...]
    shape: tuple[int, ...]
    periodic_dims: tuple[int, ...] = field(default=())

    def __post_init__(self) -> None:
        object.__setattr__(self, "lo", tuple(float(v) for v in _axis_entries("lo", self.lo, integer=False)))
        object.__setattr__(self, "hi", tuple(float(v) for v in _axis_entries("hi", self.hi, integer=False)))
        object.__setattr__(self, "shape", tuple(int(v) for v in _axis_entries("shape", self.shape, integer=True)))
        periodic = _axis_entries("periodic_dims", self.periodic_dims, integer=True)
        object.__setattr__(self, "periodic_dims", tuple(sorted(int(d) for d in periodic)))
        n = len(self.lo)
        if n < 1 or len(self.hi) != n or len(self.shape) != n:
            raise ValueError(
                f"grid lo {list(self.lo)}, hi {list(self.hi)} and shape {list(self.shape)} must have the same "
                "length >= 1"
            )
        for i, (a, b, s) in enumerate(zip(self.lo, self.hi, self.shape)):
            if not a < b:
                raise ValueError(f"grid dimension {i}: lo {a} must be below hi {b}")
            if s < (3 if i in self.periodic_dims else 2):
                raise ValueError(f"grid dimension {i}: shape {s} is too small (need >= 2, >= 3 if periodic)")
        bad = [d for d in self.periodic_dims if not 0 <= d < n]
        if bad:
            raise ValueError(f"periodic_dims {bad} outside the grid's dimensions 0..{n - 1}")

    @property
    def ndim(self) -> int:
        """Number of state dimensions ``n``."""
        return len(self.shape)

    @property
    def num_nodes(self) -> int:
        """Total number of nodes."""
        return math.prod(self.shape)

    def is_periodic(self, dim: int) -> bool:
        """Whether dimension ``dim`` wraps."""
        return dim in self.periodic_dims

    @property
    def spacings(self) -> tuple[float, ...]:
        """Node spacing per dimension."""
        return tuple(
            (b - a) / (s if self.is_periodic(i) else s - 1)
            for i, (a, b, s) in enumerate(zip(self.lo, self.hi, self.shape))
        )

    @property
    def cell_volume(self) -> float:
        """Product of the spacings (area per node in 2-D)."""
        return math.prod(self.spacings)

    def refined(self, factor: int) -> Grid:
        """This grid with every cell split into ``factor`` along each dim (the same bounds and periodic dims)."""
        shape = tuple(s * factor if self.is_periodic(d) else (s - 1) * factor + 1 for d, s in enumerate(self.shape))
        return Grid(self.lo, self.hi, shape, self.periodic_dims)

    def axis(self, dim: int, dtype: torch.dtype = torch.float64, device: torch.device | str | None = None) -> Tensor:
        """Node coordinates along ``dim``: ``(shape[dim],)``."""
        idx = torch.arange(self.shape[dim], dtype=dtype, device=device)
        return self.lo[dim] + idx * self.spacings[dim]

    def axes(self, dtype: torch.dtype = torch.float64, device: torch.device | str | None = None) -> list[Tensor]:
        """All node coordinates, one tensor per dimension."""
        return [self.axis(d, dtype, device) for d in range(self.ndim)]

    def states(self, dtype: torch.dtype = torch.float64, device: torch.device | str | None = None) -> Tensor:
        """Every node as a state: ``(*shape, n)``."""
        return torch.stack(torch.meshgrid(*self.axes(dtype, device), indexing="ij"), dim=-1)

    def node_chunks(self, nodes: int = 1 << 20, step: int = 1, dtype: torch.dtype = torch.float64) -> Iterator[Tensor]:
        """The nodes as states ``(k, n)``, at most ``nodes`` at a time in row-major order, so that a grid too large
        to hold is never held; ``step``: every ``step``-th node along each dimension only."""
        axes = [self.axis(d, dtype)[::step] for d in range(self.ndim)]
        shape = [a.numel() for a in axes]
        total = math.prod(shape)
        for start in range(0, total, nodes):
            rest = torch.arange(start, min(start + nodes, total))
            index = []
            for size in reversed(shape):
                index.append(rest % size)
                rest = rest // size
            yield torch.stack([axes[d][i] for d, i in enumerate(reversed(index))], dim=-1)

    def contains(self, states: Tensor) -> Tensor:
        """``(..., n)`` -> ``(...)`` bool: inside ``[lo, hi]`` on every non-periodic dim."""
        inside = torch.ones(states.shape[:-1], dtype=torch.bool, device=states.device)
        for d in range(self.ndim):
            if not self.is_periodic(d):
                x = states[..., d]
                inside &= (x >= self.lo[d]) & (x <= self.hi[d])
        return inside

    def edge_function(self, states: Tensor, cells: float) -> Tensor | None:
        """How far ``states`` ``(..., n)`` lie past the box inset by ``cells`` node spacings on every
        non-periodic dim, ``(...)``: ``> 0`` within ``cells`` cells of a face or outside the grid, ``<= 0``
        further in (an obstacle function in the ``c >= 0`` inside convention). None when every dim is
        periodic (no edge)."""
        out = None
        for d in range(self.ndim):
            if self.is_periodic(d):
                continue
            inset = cells * self.spacings[d]
            x = states[..., d]
            past = torch.maximum(self.lo[d] + inset - x, x - (self.hi[d] - inset))
            out = past if out is None else torch.maximum(out, past)
        return out

    def wrap(self, states: Tensor) -> Tensor:
        """Map periodic coordinates into ``[lo, hi)``; other coordinates unchanged. ``(..., n)``."""
        if not self.periodic_dims:
            return states
        out = states.clone()
        for d in self.periodic_dims:
            period = self.hi[d] - self.lo[d]
            out[..., d] = torch.remainder(states[..., d] - self.lo[d], period) + self.lo[d]
        return out

    def stencil(self, states: Tensor, dtype: torch.dtype = torch.float64) -> Stencil:
        """The multilinear interpolation stencil of ``states`` ``(N, n)``, computed in ``dtype``.

        Build it once and :meth:`gather` any number of node arrays with it (several frames, value
        and gradient channels): the corner indices and weights are shared.
        """
        if states.ndim != 2 or states.shape[-1] != self.ndim:
            raise ValueError(f"states must be (N, {self.ndim}), got {tuple(states.shape)}")
        states = states.to(dtype=dtype)
        index: Tensor | None = None
        weights: Tensor | None = None
        stride = self.num_nodes
        for d in range(self.ndim):
            n_d = self.shape[d]
            stride //= n_d
            periodic = self.is_periodic(d)
            top = n_d - (1 if periodic else 2)
            s = (states[:, d] - self.lo[d]) / self.spacings[d]
            if periodic:
                s = torch.remainder(s, n_d)
            i0 = torch.floor(s).clamp_(0, top)
            lower = i0.long().clamp_(0, top)  # the second clamp sends NaN coordinates to a cell (weights stay NaN)
            step: Tensor | int = (torch.remainder(lower + 1, n_d) - lower) * stride if periodic else stride
            lower *= stride
            w = s - i0
            pair_index = torch.stack([lower, lower + step])
            pair_weights = torch.stack([1 - w, w])
            # corner k + 2**d * bit: the corners so far, then the same corners one node up in dim d
            index = pair_index if index is None else (pair_index.unsqueeze(1) + index).flatten(0, 1)
            weights = pair_weights if weights is None else (pair_weights.unsqueeze(1) * weights).flatten(0, 1)
        if index is None or weights is None:
            raise ValueError("a grid has at least one dimension")
        return Stencil(index, weights.unsqueeze(-1), ~self.contains(states))

    def gather(self, rows: Tensor, stencil: Stencil) -> Tensor:
        """Interpolate node data ``rows`` ``(num_nodes, c)`` (flat, C order) with a :meth:`stencil`:
        ``(N, c)``, NaN rows for states outside a non-periodic bound.

        Corners are accumulated in a fixed order, one fused multiply-add per corner over the ``(N, c)``
        rows it gathers (a corner-major ``(2**n, N, c)`` gather, scaled and summed, moves several
        times the memory), so each channel's result does not depend on the other channels: gathering
        ``[V, dV/dx]`` together gives the same ``V`` as gathering ``V`` alone.
        """
        if rows.ndim != 2 or rows.shape[0] != self.num_nodes:
            raise ValueError(f"rows must be ({self.num_nodes}, c), got {tuple(rows.shape)}")
        result = rows.index_select(0, stencil.index[0]).mul_(stencil.weights[0])
        for k in range(1, stencil.index.shape[0]):
            result.addcmul_(rows.index_select(0, stencil.index[k]), stencil.weights[k])
        return result.masked_fill_(stencil.outside.unsqueeze(-1), math.nan)

    def interpolate(self, values: Tensor, states: Tensor) -> Tensor:
        """Multilinear interpolation of node data at arbitrary states.

        Args:
            values: ``(*shape)`` or ``(*shape, c)`` node data (several channels, e.g. a gradient).
            states: ``(N, n)`` query states.

        Returns:
            ``(N,)`` or ``(N, c)``; NaN rows for states outside a non-periodic bound.
        """
        if tuple(values.shape[: self.ndim]) != self.shape:
            raise ValueError(f"values of shape {tuple(values.shape)} do not start with the grid shape {self.shape}")
        if states.ndim != 2 or states.shape[-1] != self.ndim:
            raise ValueError(f"states must be (N, {self.ndim}), got {tuple(states.shape)}")
        channels = values.shape[self.ndim :]
        stencil = self.stencil(states.to(device=values.device), values.dtype)
        result = self.gather(values.reshape(self.num_nodes, -1), stencil)
        return result.reshape(states.shape[0], *channels)

    @classmethod
    def from_config(
        cls,
        lo: Sequence[float],
        hi: Sequence[float],
        shape: Sequence[int],
        periodic_dims: Sequence[int] = (),
        *,
        label: str = "grid",
    ) -> Grid:
        """Build from config lists (same arguments as the constructor); errors name the config key
        ``<label>.lo`` / ``.hi`` / ``.shape`` (``label``: where the grid sits in the config)."""
        lo = check_numbers(f"{label}.lo", lo)
        hi = check_numbers(f"{label}.hi", hi)
        shape = check_numbers(f"{label}.shape", shape, integer=True, minimum=2)
        periodic_dims = check_numbers(f"{label}.periodic_dims", periodic_dims, integer=True, minimum=0)
        try:
            return cls(lo, hi, shape, periodic_dims)
        except ValueError as err:
            raise ValueError(f"{label}: {err}") from err


class StencilCache:
    """The interpolation stencils of one set of states, for a caller that reads several grid values at them
    (Algorithm 1 reads every value of a step at the same states): one stencil per grid and dtype, kept while
    the states are the same tensor object, unmodified since (its version counter; an inference tensor has
    none and is never cached). The caller that owns the cache decides its life (a stepper keeps one)."""

    def __init__(self) -> None:
        self._states: Tensor | None = None
        self._version = -1
        self._stencils: dict[tuple[Grid, torch.dtype], Stencil] = {}

    def stencil(self, grid: Grid, states: Tensor, dtype: torch.dtype) -> Stencil:
        """``grid.stencil(states, dtype)``, computed once for these states."""
        if states.is_inference():
            return grid.stencil(states, dtype)
        if states is not self._states or states._version != self._version:
            self._states, self._version, self._stencils = states, states._version, {}
        key = (grid, dtype)
        if key not in self._stencils:
            self._stencils[key] = grid.stencil(states, dtype)
        return self._stencils[key]
