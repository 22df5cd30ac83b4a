"""One held step's bounds on the cells: how far a state can move, and where a value can end.

Over a held step of ``delta`` seconds from a state ``x`` in cell ``c`` with the control ``u`` held, the state
stays in ``c``'s window ``W(c)`` (``c`` grown by ``r_d`` cells along each dim, :attr:`StepBounds.radius`)
when ``delta`` times the velocity enclosure over ``W(c)`` is at most ``r_d`` cells along every dim: while
the state is in ``W(c)`` its speed is bounded so, so it cannot leave. It then stays in its sweep
``E = c + delta [min(vlo, 0), max(vhi, 0)]``, and its displacement ``D`` lies in ``delta`` times the
enclosure over ``E`` (:func:`neural_ras.dynamics.enclosure.velocity_enclosure`), for every disturbance
signal. A step is safe when ``E`` lies inside the grid and clear of the obstacles (:meth:`StepBounds.clear`).

For node values ``V`` (step start) and ``V'`` (step end) with multilinear interpolants, a state ``x`` in ``c``
and its end ``y = x + D``, the proof needs ``V'(y) <= L'`` for the states with ``V(x) <= L``. For any
multiplier ``lambda >= 0`` that holds when ``V'(y) - lambda V(x) <= L' - lambda L`` for every ``x`` of ``c`` (an
S-procedure: on those states ``lambda (L - V(x)) >= 0``); :meth:`StepBounds.landing_bound` bounds the left side,
``M(lambda)``. ``lambda = 1`` asks that ``V`` rise by at most ``L' - L`` anywhere in the cell, ``lambda = 0``
that every end lie below ``L'``; between them, the states far below ``L`` lend their slack to those near it.
``M`` is exact for the multilinear pieces: the ends in a cell ``c'`` come from a sub-box of ``c``, on which
``V'(x + D) - lambda V(x)`` is multilinear in ``x`` and in ``D``, so its greatest value is at a pair of vertices
(the change over time and the motion stay correlated state by state). And ``V'(y) <= max`` of ``V'``'s nodes
over ``W(c)`` whatever the control (:meth:`StepBounds.window_max`).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterator
from dataclasses import dataclass

import torch
from torch import Tensor

from neural_ras.certification.proof.cells import CellGrid, clear_of, corner_bits, multilinear
from neural_ras.dynamics.enclosure import velocity_enclosure
from neural_ras.problem import Problem


def candidate_controls(dynamics, levels: int) -> Tensor:
    """``(U, m)``: every combination of ``levels`` evenly spaced values per control dim of ``dynamics`` (the box's
    ends included), in a fixed order; a ValueError when a table's byte cannot index them."""
    count = levels ** dynamics.control_dim
    if count > 255:
        raise ValueError(f"proof.control_levels={levels} gives {count} candidate controls for "
                         f"{dynamics.control_dim} control inputs; a table holds at most 255")
    axes = [torch.linspace(a, b, levels, dtype=torch.float64) for a, b in zip(dynamics.control_lo, dynamics.control_hi)]
    grids = torch.meshgrid(*axes, indexing="ij")
    return torch.stack([g.reshape(-1) for g in grids], -1)


def grid_speed(problem: Problem, controls: Tensor) -> Tensor:
    """``(n,)``: the most ``|x'_d|`` anywhere in the grid under any of ``controls`` and any disturbance."""
    lo = torch.tensor(problem.grid.lo, dtype=torch.float64)
    hi = torch.tensor(problem.grid.hi, dtype=torch.float64)
    speeds = [torch.maximum(*(v.abs() for v in velocity_enclosure(problem.dynamics, lo, hi, u))) for u in controls]
    return torch.stack(speeds).max(0).values


CHUNK_ELEMENTS = 1 << 22
"""About how many float64 a chunk of :meth:`StepBounds.landing_bound`'s work arrays holds (32 MiB each)."""


def multiplied(multipliers: Tensor, values: Tensor) -> Tensor:
    """``(R, K, P)``: ``values`` ``(R, P)`` times each of ``multipliers`` ``(K,)``."""
    return multipliers.view(1, -1, 1) * values.unsqueeze(1)


def neighbours(cells: CellGrid, flat: Tensor, offset: tuple[int, ...]) -> Tensor:
    """The flat index of the cell at ``offset`` (entries in -1, 0, 1) from each cell ``flat`` ``(S,)``; the cell
    count (one past the last) where it lies beyond a non-periodic face."""
    strides = [math.prod(cells.shape[d + 1:]) for d in range(cells.ndim)]
    out, off, rest = torch.zeros_like(flat), torch.zeros_like(flat, dtype=torch.bool), flat
    for d in range(cells.ndim):
        idx = torch.div(rest, strides[d], rounding_mode="floor") + offset[d]
        rest = rest % strides[d]
        if cells.grid.is_periodic(d):
            idx = idx % cells.shape[d]
        else:
            off |= (idx < 0) | (idx >= cells.shape[d])
        out = out + idx.clamp(0, cells.shape[d] - 1) * strides[d]
    return torch.where(off, torch.full_like(out, math.prod(cells.shape)), out)


@dataclass(frozen=True)
class StepBounds:
    """The static part of a held step on every cell (see the module docstring).

    Attributes:
        cells: the cells.
        delta: the held step, seconds.
        controls: ``(U, m)`` candidate controls.
        radius: ``r_d``, the cells a held step can move along each dim.
        input_matrix: ``(n, m)`` ``G_u`` (the same at every state).
        move_lo, move_hi: ``(C, U, n)`` displacement bounds over one held step (``C`` cells, flat).
        sweep_lo, sweep_hi: ``(C, U, n)`` the box the state stays in over the step.
        valid: ``(C, U)`` bool: the window argument holds and the sweep lies inside the grid.
    """

    cells: CellGrid
    delta: float
    controls: Tensor
    radius: tuple[int, ...]
    input_matrix: Tensor
    move_lo: Tensor
    move_hi: Tensor
    sweep_lo: Tensor
    sweep_hi: Tensor
    valid: Tensor

    @classmethod
    def build(cls, problem: Problem, cells: CellGrid, delta: float, controls: Tensor) -> StepBounds:
        """The bounds of held steps of ``delta`` seconds under ``controls``: the radius from the velocity
        enclosure over the whole grid (then every window argument holds inside the grid)."""
        h = torch.tensor(cells.spacings, dtype=torch.float64)
        radius = tuple(int(r) for r in torch.ceil(delta * grid_speed(problem, controls) / h - 1e-9).clamp(min=1))
        wlo, whi = cells.boxes(radius)
        clo, chi = cells.boxes((0,) * cells.ndim)
        reach = h * torch.tensor(radius, dtype=torch.float64)
        grid_lo, grid_hi = torch.tensor(cells.grid.lo), torch.tensor(cells.grid.hi)
        periodic = torch.tensor([cells.grid.is_periodic(d) for d in range(cells.ndim)])
        rows: list[list[Tensor]] = [[], [], [], [], []]
        for u in controls:
            vlo, vhi = velocity_enclosure(problem.dynamics, wlo, whi, u)
            far_lo, far_hi = delta * vlo, delta * vhi
            contained = ((far_lo.abs() <= reach) & (far_hi.abs() <= reach)).all(-1)
            elo, ehi = clo + far_lo.clamp(max=0), chi + far_hi.clamp(min=0)
            in_grid = (periodic | ((elo >= grid_lo) & (ehi <= grid_hi))).all(-1)
            vlo, vhi = velocity_enclosure(problem.dynamics, elo, ehi, u)
            for row, part in zip(rows, (delta * vlo, delta * vhi, elo, ehi)):
                row.append(part.reshape(-1, cells.ndim))
            rows[4].append((contained & in_grid).reshape(-1))
        gu = problem.dynamics.control_matrix(torch.zeros(1, cells.ndim, dtype=torch.float64))[0]
        return cls(cells, delta, controls, radius, gu, *(torch.stack(row, 1) for row in rows))

    def clear(self, shape) -> Tensor:
        """``(C, U)`` bool: every cell's sweep under each control lies outside the set ``shape``."""
        return clear_of(shape, self.sweep_lo, self.sweep_hi)

    def window_max(self, nodes: Tensor) -> Tensor:
        """``(C,)``: the greatest node value over every cell's window (``inf`` where it leaves the grid), an
        upper bound of the interpolant anywhere a held step from the cell can end."""
        return self.cells.window(self.cells.corner_max(nodes), torch.maximum, torch.inf, self.radius).reshape(-1)

    def landing_bound(self, start: Tensor, end: Tensor, flat: Tensor, multipliers: Tensor) -> Tensor:
        """``M`` ``(S, U, K)``: for the cells ``flat`` ``(S,)``, every control and each multiplier ``lambda`` of
        ``multipliers`` ``(K,)``, an upper bound of ``V'(y) - lambda V(x)`` over the states ``x`` of the cell and
        every disturbance signal (``y`` the step's end; ``start`` ``V`` and ``end`` ``V'`` node values); ``inf``
        where the cell and control are not :attr:`valid` (the greatest of :meth:`_pieces`)."""
        out = torch.full((flat.numel(), self.controls.shape[0], multipliers.numel()), -torch.inf, dtype=torch.float64)
        for rows, cols, _, best in self._pieces(start, end, flat, multipliers):
            out[rows, cols] = torch.maximum(out[rows, cols], best)
        return torch.where(self.valid[flat].unsqueeze(-1), out, torch.full_like(out, torch.inf))

    def landing_thresholds(self, start: Tensor, end: Tensor, flat: Tensor, multipliers: Tensor, next_levels: Tensor,
                           margin: float) -> Tensor:
        """``tau`` ``(S, U)``: for the cells ``flat`` ``(S,)`` and every control, the greatest level ``L`` with which
        the states ``x`` of the cell with ``V(x) <= L`` end, for every disturbance signal, in a cell ``c'`` with
        ``V'(y) <= L'(c') - margin`` (``next_levels`` ``(C,)``: ``L'`` per cell, flat): for each cell ``c'`` the
        end can lie in, a multiplier ``lambda`` with ``M_c'(lambda) + lambda L <= L'(c') - margin``, so ``tau =
        min_c' max_lambda (L'(c') - margin - M_c') / lambda`` (``lambda = 0``: every level or none); ``-inf`` where
        the cell and control are not :attr:`valid`."""
        tau = torch.full((flat.numel(), self.controls.shape[0]), torch.inf, dtype=torch.float64)
        for rows, cols, near, best in self._pieces(start, end, flat, multipliers):
            room = (next_levels[near] - margin).unsqueeze(-1) - best
            any_level = torch.where(room >= 0, torch.inf, -torch.inf)
            piece = torch.where(multipliers > 0, room / multipliers.clamp(min=1e-300), any_level).max(-1).values
            tau[rows, cols] = torch.minimum(tau[rows, cols], piece)
        return torch.where(self.valid[flat], tau, torch.full_like(tau, -torch.inf))

    def _pieces(self, start: Tensor, end: Tensor, flat: Tensor, multipliers: Tensor
                ) -> Iterator[tuple[Tensor, Tensor, Tensor, Tensor]]:
        """``(rows, cols, near, M)`` per cell ``c'`` a step's end can lie in, for the pairs (cell ``flat[rows]``,
        control ``cols``) that can end there: ``near`` the flat index of ``c'``, ``M`` ``(R, K)`` the bound of
        ``V'(y) - lambda V(x)`` over those ends, on chunks of ``flat`` that keep the work arrays near
        :data:`CHUNK_ELEMENTS` (every cell's corner values read once per call).

        Per cell ``c'`` (at ``o`` cells from ``c``): the ends in ``c'`` come from the sub-box of ``c`` that ``c' -
        D`` meets, with ``D`` in the displacement box cut to ``c' - c``; there ``V'(x + D)`` is ``c'``'s
        multilinear polynomial, so ``V'(x + D) - lambda V(x)`` is multilinear in ``x`` for a fixed ``D`` and in
        ``D`` for a fixed ``x``, and its greatest value is at a vertex of the sub-box and one of the cut box
        (exact, not first order: the change over time and the motion stay correlated state by state). With
        ``lambda = 0`` it is also at most ``c'``'s greatest corner."""
        cells, n = self.cells, self.cells.ndim
        h = torch.tensor(cells.spacings, dtype=torch.float64)
        bits = corner_bits(n)
        before_all, after_all = cells.corner_values(start), cells.corner_values(end)
        greatest = after_all.max(-1).values
        at_zero = multipliers == 0
        size = max(1, CHUNK_ELEMENTS // (self.controls.shape[0] * 4 ** n * n))
        for first in range(0, flat.numel(), size):
            chunk = flat[first:first + size]
            before_chunk = before_all[chunk]
            dlo, dhi = self.move_lo[chunk], self.move_hi[chunk]
            for offset in itertools.product(*(range(-r, r + 1) for r in self.radius)):
                o = torch.tensor(offset, dtype=torch.float64)
                a, b = torch.maximum(dlo, (o - 1) * h), torch.minimum(dhi, (o + 1) * h)
                rows, cols = ((a <= b).all(-1) & self.valid[chunk]).nonzero(as_tuple=True)
                near = neighbours(cells, chunk[rows], offset)
                inside = near < greatest.numel()  # a valid sweep ends beyond a face only on it, in the cell itself
                rows, cols, near = rows[inside], cols[inside], near[inside]
                if not rows.numel():
                    continue
                a, b = a[rows, cols] / h, b[rows, cols] / h
                corner = torch.where(bits.bool(), (o + 1 - a).clamp(max=1).unsqueeze(1),
                                     (o - b).clamp(min=0).unsqueeze(1))
                before = multiplied(multipliers, multilinear(corner, before_chunk[rows]))
                disp = torch.where(bits.bool(), b.unsqueeze(1), a.unsqueeze(1))  # (R, 2^n, n): the cut box's vertices
                ends = ((corner - o).unsqueeze(1) + disp.unsqueeze(2)).flatten(1, 2)
                after = multilinear(ends, after_all[near]).reshape(rows.numel(), bits.shape[0], 1, -1)
                best = (after - before.unsqueeze(1)).amax(dim=(1, 3))
                best[:, at_zero] = torch.minimum(best[:, at_zero], greatest[near].unsqueeze(-1))
                yield rows + first, cols, near, best

    def descent(self, gradients: tuple[Tensor, Tensor]) -> Tensor:
        """``(C,)`` each cell's candidate that lowers ``V'`` fastest by the midpoint of its gradient ranges
        (``gradients``, :meth:`CellGrid.gradient_ranges`; ``min_u p . G_u u``): the control of a cell from which
        every control is proven."""
        glo, ghi = gradients
        slope = (0.5 * (glo + ghi)).reshape(-1, self.cells.ndim)
        return (slope @ self.input_matrix @ self.controls.T).argmin(-1)
