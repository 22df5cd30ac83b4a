"""One held step's bounds on the cells: how far a state can move, and how much a value can rise.

Over a held step of ``delta`` seconds from a state ``x`` in cell ``c`` with the control ``u`` held, the state
stays in ``c``'s window ``W(c)`` (``c`` grown by ``r_d`` cells along each dim, :attr:`StepBounds.radius`)
when ``delta`` times the velocity enclosure over ``W(c)`` is at most ``r_d`` cells along every dim: while
the state is in ``W(c)`` its speed is bounded so, so it cannot leave. It then stays in its sweep
``E = c + delta [min(vlo, 0), max(vhi, 0)]``, and its displacement ``D`` lies in ``delta`` times the
enclosure over ``E`` (:func:`neural_ras.dynamics.enclosure.velocity_enclosure`), for every disturbance
signal. A step is safe when ``E`` lies inside the grid and clear of the obstacles (:meth:`StepBounds.clear`).

For node values ``V`` (step start) and ``V'`` (step end) with multilinear interpolants, a state ``x`` in ``c``
and its end ``y = x + D``:

``V'(y) - V(x) = [V'(x) - V(x)] + [V'(y) - V'(x)] <= max_corners(V' - V) + max_c' sum_d max(P_d(c') * D_d)``

(:meth:`StepBounds.rise`, ``beta``): ``P_d(c')`` the range of ``dV'/dx_d`` on cell ``c'`` (between its least
and greatest edge difference over ``h_d``), ``P_d * D_d`` an interval product, and ``c'`` every cell the
segment ``x -> y`` can meet (along ``d``, the cell ``o`` ahead only where ``D_d`` can exceed ``o - 1``
cells, and the same behind). Taking each cell's own ranges, where the gradient drops across a face in the
direction of motion (a ``min``-type kink) the bound is the start cell's. And ``V'(y) <= max`` of ``V'``'s
nodes over ``W(c)`` whatever the control (:meth:`StepBounds.window_max`). Cells finer than the held step's
motion (``r_d > 1``, :attr:`ProofSettings.refine`) keep the bound's terms apart less: the corners of a small
cell see little of the time change's variation, and a state far from a face meets only its own cell.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import torch
from torch import Tensor

from neural_ras.certification.proof.cells import CellGrid, clear_of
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


def _products(plo: Tensor, phi: Tensor, dlo: Tensor, dhi: Tensor) -> Tensor:
    """``sum_d max([plo, phi]_d * [dlo, dhi]_d)`` over the last dim."""
    return torch.stack([plo * dlo, plo * dhi, phi * dlo, phi * dhi]).max(0).values.sum(-1)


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

    def least_rise(self, start: Tensor, end: Tensor, gradients: tuple[Tensor, Tensor]) -> Tensor:
        """``(C,)``: a lower bound of every ``beta`` of a cell (its corners' least change less the most the
        gradient over its window can move ``V'`` under any control): a cell whose least corner is above
        ``L' - least_rise`` fails at every level it meets, however tight its ``beta``. ``gradients``:
        ``end``'s :meth:`CellGrid.gradient_ranges`."""
        time_part = self.cells.corner_min(end - start).reshape(-1)
        glo, ghi = gradients
        slope = self.cells.window(torch.maximum(glo.abs(), ghi.abs()), torch.maximum, 0.0, self.radius)
        slope = slope.reshape(-1, self.cells.ndim)
        move = torch.maximum(self.move_lo.abs(), self.move_hi.abs()).max(1).values
        return time_part - (slope * move).sum(-1)

    def rise(self, start: Tensor, end: Tensor, gradients: tuple[Tensor, Tensor], flat: Tensor) -> Tensor:
        """``beta`` ``(S, U)`` on the cells ``flat`` ``(S,)`` for node values ``start`` ``V`` and ``end`` ``V'``
        ``(*grid.shape)`` (module docstring; ``gradients``: ``end``'s :meth:`CellGrid.gradient_ranges`); ``inf``
        where the cell and control are not :attr:`valid`."""
        cells = self.cells
        time_part = cells.corner_max(end - start).reshape(-1)[flat]
        glo, ghi = gradients
        pad = torch.zeros(1, cells.ndim, dtype=glo.dtype)
        glo, ghi = torch.cat([glo.reshape(-1, cells.ndim), pad]), torch.cat([ghi.reshape(-1, cells.ndim), pad])
        dlo, dhi = self.move_lo[flat], self.move_hi[flat]
        best = torch.full(dlo.shape[:-1], -torch.inf, dtype=dlo.dtype)
        h = cells.spacings
        for offset in itertools.product(*(range(-r, r + 1) for r in self.radius)):
            reach = torch.ones_like(best, dtype=torch.bool)
            for d, o in enumerate(offset):
                if o:
                    reach &= dhi[..., d] > (o - 1) * h[d] if o > 0 else dlo[..., d] < (o + 1) * h[d]
            near = neighbours(cells, flat, offset)
            value = _products(glo[near].unsqueeze(1), ghi[near].unsqueeze(1), dlo, dhi)
            best = torch.where(reach, torch.maximum(best, value), best)
        beta = time_part.unsqueeze(-1) + best
        return torch.where(self.valid[flat], beta, torch.full_like(beta, torch.inf))

    def descent(self, gradients: tuple[Tensor, Tensor]) -> Tensor:
        """``(C,)`` each cell's candidate that lowers ``V'`` fastest by the midpoint of its gradient ranges
        (``gradients``, :meth:`CellGrid.gradient_ranges`; ``min_u p . G_u u``): the control of a cell from which
        every control is proven."""
        glo, ghi = gradients
        slope = (0.5 * (glo + ghi)).reshape(-1, self.cells.ndim)
        return (slope @ self.input_matrix @ self.controls.T).argmin(-1)
