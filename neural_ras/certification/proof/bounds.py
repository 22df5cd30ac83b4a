"""One held step's bounds on the cells: how far a state can move, and where a value can end.

Over a held step of ``delta`` seconds from a state ``x`` in cell ``c`` with the control ``u`` held, the state
stays in ``c``'s window ``W(c)`` (``c`` grown by ``r_d`` cells along each dim, :attr:`StepBounds.radius`)
when ``delta`` times the velocity enclosure over ``W(c)`` is at most ``r_d`` cells along every dim: while
the state is in ``W(c)`` its speed is bounded so, so it cannot leave. It then stays in its sweep
``E = c + delta [min(vlo, 0), max(vhi, 0)]``, and its displacement ``D`` lies in ``delta`` times the
enclosure over ``E`` (:func:`neural_ras.dynamics.enclosure.velocity_enclosure`), for every disturbance
signal; taken over sub-steps, each with the sweep of its own stretch, both boxes follow the motion's change
over the step (:func:`held_move`). A step is safe when ``E`` lies inside the grid and clear of the obstacles
(:meth:`StepBounds.clear`).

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

A displacement box holds the motion of every state of its box, so where the drift depends on the state (``x1' =
x2``: the cell's spread of ``x2`` times ``delta``) it pairs a state with motions only other states make. With
``split > 1`` a cell's states are bounded in parts (:func:`cell_parts`), each with the displacement box of its
own sweep and its own multipliers, one control for the cell.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterator
from dataclasses import dataclass

import torch
from torch import Tensor

from neural_ras.certification.proof.cells import CellGrid, clear_of, corner_bits, multilinear, multilinear_grid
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


def neighbours(cells: CellGrid, flat: Tensor, offset: Tensor) -> Tensor:
    """The flat index of the cell at ``offset`` ``(S, n)`` int64 (cells along each dim) from each cell ``flat``
    ``(S,)``; the cell count (one past the last) where it lies beyond a non-periodic face."""
    strides = [math.prod(cells.shape[d + 1:]) for d in range(cells.ndim)]
    out, off, rest = torch.zeros_like(flat), torch.zeros_like(flat, dtype=torch.bool), flat
    for d in range(cells.ndim):
        idx = torch.div(rest, strides[d], rounding_mode="floor") + offset[:, d]
        rest = rest % strides[d]
        if cells.grid.is_periodic(d):
            idx = idx % cells.shape[d]
        else:
            off |= (idx < 0) | (idx >= cells.shape[d])
        out = out + idx.clamp(0, cells.shape[d] - 1) * strides[d]
    return torch.where(off, torch.full_like(out, math.prod(cells.shape)), out)


def drift_dims(dynamics, lo: Tensor, hi: Tensor) -> tuple[int, ...]:
    """The dims the drift's enclosure over the boxes ``[lo, hi]`` ``(..., n)`` depends on: those whose collapse to
    the box's lower face narrows some bound of some box."""
    flo, fhi = dynamics.drift_enclosure(lo, hi)
    dims = []
    for d in range(lo.shape[-1]):
        flat = hi.clone()
        flat[..., d] = lo[..., d]
        glo, ghi = dynamics.drift_enclosure(lo, flat)
        if bool(((glo > flo) | (ghi < fhi)).any()):
            dims.append(d)
    return tuple(dims)


def cell_parts(dynamics, lo: Tensor, hi: Tensor, split: int) -> Tensor:
    """``(P, 2, n)``: the parts a cell's states are bounded in, ``[lo, hi]`` in the cell's unit coordinates:
    ``split`` equal slices along every dim the drift depends on over the cells ``[lo, hi]`` (:func:`drift_dims`:
    there a part's displacement box is narrower than the cell's, and the motion stays correlated with the
    state), whole along the others; ``P = split ** k``."""
    n = lo.shape[-1]
    dims = drift_dims(dynamics, lo, hi) if split > 1 else ()
    edges = [torch.linspace(0.0, 1.0, split + 1, dtype=torch.float64) if d in dims
             else torch.tensor([0.0, 1.0], dtype=torch.float64) for d in range(n)]
    slices = [torch.stack([e[:-1], e[1:]], -1) for e in edges]
    return torch.stack([torch.stack(part, -1) for part in itertools.product(*slices)])


def held_move(dynamics, lo: Tensor, hi: Tensor, control: Tensor, delta: float, window: tuple[Tensor, Tensor],
              substeps: int) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """``(move_lo, move_hi, sweep_lo, sweep_hi)`` ``(..., n)``: the displacement over a held step of ``delta``
    seconds of every state of the boxes ``[lo, hi]`` ``(..., n)`` under ``control`` held, for every disturbance
    signal, and the box the states stay in over the step, given the velocity enclosure ``window`` over the
    states' windows (valid over the whole step by the window argument).

    The step is enclosed in ``substeps`` sub-steps of ``h = delta / substeps``: with the displacement ``D_j``
    after ``j`` of them, the states stay in ``E_j = [lo, hi] + D_j + h [min(window_lo, 0), max(window_hi, 0)]``
    over sub-step ``j``, so their velocity lies in the enclosure over ``E_j`` and ``D_{j+1} = D_j + h
    enclosure(E_j)``. Over a short sub-step the velocity varies little, so the displacement follows its change
    over the step (a turn, an acceleration) instead of ``delta`` times its range over the whole sweep; one
    sub-step is that whole-sweep box."""
    span = delta / substeps
    slow, fast = span * window[0].clamp(max=0), span * window[1].clamp(min=0)
    move_lo, move_hi = torch.zeros_like(lo), torch.zeros_like(hi)
    sweep_lo, sweep_hi = lo + slow, hi + fast
    for _ in range(substeps):
        sub_lo, sub_hi = lo + move_lo + slow, hi + move_hi + fast
        sweep_lo, sweep_hi = torch.minimum(sweep_lo, sub_lo), torch.maximum(sweep_hi, sub_hi)
        vlo, vhi = velocity_enclosure(dynamics, sub_lo, sub_hi, control)
        move_lo, move_hi = move_lo + span * vlo, move_hi + span * vhi
    return move_lo, move_hi, sweep_lo, sweep_hi


def empty_at_least(levels: Tensor, least: Tensor) -> Tensor:
    """``levels`` with each cell (or part) that holds no state of its set (level below its least corner ``least``,
    the same shape) at the greatest such level, just below its least corner: the same set, and every bound that
    reads the level as room (:meth:`StepBounds.landing_thresholds`) gets the most."""
    return torch.maximum(levels, torch.nextafter(least, torch.full_like(least, -torch.inf)))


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
        parts: ``(P, 2, n)`` the parts each cell's states are bounded in, ``[lo, hi]`` in the cell's unit
            coordinates (:func:`cell_parts`; one part, the whole cell, without a split).
        part_move_lo, part_move_hi: ``(C, P, U, n)`` the displacement bounds of each part's states.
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
    parts: Tensor
    part_move_lo: Tensor
    part_move_hi: Tensor

    @classmethod
    def build(cls, problem: Problem, cells: CellGrid, delta: float, controls: Tensor, split: int = 1,
              enclosure_steps: int = 1) -> StepBounds:
        """The bounds of held steps of ``delta`` seconds under ``controls``: the radius from the velocity
        enclosure over the whole grid (then every window argument holds inside the grid); each cell's states
        bounded in ``split`` parts along every dim the drift depends on (:func:`cell_parts`), each part's
        displacement and sweep enclosed over ``enclosure_steps`` sub-steps (:func:`held_move`)."""
        h = torch.tensor(cells.spacings, dtype=torch.float64)
        # no rounding down: the speed bound is widened outwards, and a window that a held step can just reach
        # must hold its far end
        radius = tuple(int(r) for r in torch.ceil(delta * grid_speed(problem, controls) / h).clamp(min=1))
        wlo, whi = cells.boxes(radius)
        clo, chi = cells.boxes((0,) * cells.ndim)
        reach = h * torch.tensor(radius, dtype=torch.float64)
        grid_lo, grid_hi = torch.tensor(cells.grid.lo), torch.tensor(cells.grid.hi)
        periodic = torch.tensor([cells.grid.is_periodic(d) for d in range(cells.ndim)])
        parts = cell_parts(problem.dynamics, clo, chi, split)
        rows: list[list[Tensor]] = [[], [], [], [], [], [], []]
        for u in controls:
            window = velocity_enclosure(problem.dynamics, wlo, whi, u)
            contained = ((delta * window[0]).abs() <= reach) & ((delta * window[1]).abs() <= reach)
            move = held_move(problem.dynamics, clo, chi, u, delta, window, enclosure_steps)
            in_grid = (periodic | ((move[2] >= grid_lo) & (move[3] <= grid_hi))).all(-1)
            for row, side in zip(rows, move):
                row.append(side.reshape(-1, cells.ndim))
            rows[4].append((contained.all(-1) & in_grid).reshape(-1))
            if parts.shape[0] > 1:
                moves = [held_move(problem.dynamics, clo + lo * h, clo + hi * h, u, delta, window, enclosure_steps)[:2]
                         for lo, hi in parts]
                for row, side in zip(rows[5:], zip(*moves)):
                    row.append(torch.stack(side, -2).reshape(-1, parts.shape[0], cells.ndim))
        gu = problem.dynamics.control_matrix(torch.zeros(1, cells.ndim, dtype=torch.float64))[0]
        move_lo, move_hi, sweep_lo, sweep_hi, valid = (torch.stack(row, 1) for row in rows[:5])
        part_lo, part_hi = ((torch.stack(row, 2) for row in rows[5:]) if parts.shape[0] > 1
                            else (move_lo.unsqueeze(1), move_hi.unsqueeze(1)))
        return cls(cells, delta, controls, radius, gu, move_lo, move_hi, sweep_lo, sweep_hi, valid, parts, part_lo,
                   part_hi)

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
        count, k = self.controls.shape[0], multipliers.numel()
        corners = self.cells.corner_values(start), self.cells.corner_values(end)
        for rows, cols, _, _, best in self._pieces(*corners, flat, multipliers, self.valid[flat]):
            index = ((rows * count + cols) * k).unsqueeze(-1) + torch.arange(k)
            out.view(-1).scatter_reduce_(0, index.reshape(-1), best.reshape(-1), "amax")
        return torch.where(self.valid[flat].unsqueeze(-1), out, torch.full_like(out, torch.inf))

    def landing_thresholds(self, start: Tensor, end: Tensor, flat: Tensor, multipliers: Tensor, next_levels: Tensor,
                           margin: float, allowed: Tensor | None = None, first: Tensor | None = None) -> Tensor:
        """``tau`` ``(S, U)``: for the cells ``flat`` ``(S,)`` and every control, the greatest level ``L`` with which
        the states ``x`` of the cell with ``V(x) <= L`` end, for every disturbance signal, in a cell ``c'`` with
        ``V'(y) <= L'(c') - margin`` (``next_levels`` ``(C,)``: ``L'`` per cell, flat). Per part of the cell
        (:attr:`parts`) and cell ``c'`` its states can end in, a multiplier ``lambda`` with ``M_c'(lambda) +
        lambda L <= L'(c') - margin``: the part passes at every level up to ``tau_p = min_c' max_lambda (L'(c') -
        margin - M_c') / lambda`` (``lambda = 0``: every level or none) and, holding no state below its least
        corner ``v_p``, at every level below ``v_p``; so ``tau = min_p max(tau_p, v_p^-)``. ``-inf`` where the
        cell and control are not :attr:`valid` or, with ``allowed`` ``(S, U)`` bool, not allowed. With ``first``
        ``(S,)`` a control per cell: that control first (where allowed), and the others (``-inf`` where not
        bounded) only where it leaves part of the cell out of its set (``tau`` below the cell's greatest
        corner)."""
        corners = self.cells.corner_values(start), self.cells.corner_values(end)
        # a cell c' whose corners are all below its level passes every piece that ends in it (lambda = 0)
        needed = corners[1].max(-1).values > next_levels - margin
        vertices = torch.where(corner_bits(self.cells.ndim).bool(), self.parts[:, 1:], self.parts[:, :1])
        points = vertices.reshape(1, -1, self.cells.ndim).expand(flat.numel(), -1, -1)
        least = multilinear(points, corners[0][flat]).reshape(flat.numel(), self.parts.shape[0], -1).min(-1).values

        def bounded(asked: Tensor) -> Tensor:
            tau = torch.full((flat.numel(), self.parts.shape[0], asked.shape[1]), torch.inf, dtype=torch.float64)
            for rows, cols, part, near, best in self._pieces(*corners, flat, multipliers, asked, needed):
                room = (next_levels[near] - margin).unsqueeze(-1) - best
                any_level = torch.where(room >= 0, torch.inf, -torch.inf)
                piece = torch.where(multipliers > 0, room / multipliers.clamp(min=1e-300), any_level).max(-1).values
                index = (rows * self.parts.shape[0] + part) * asked.shape[1] + cols
                tau.view(-1).scatter_reduce_(0, index, piece, "amin")
            tau = empty_at_least(tau, least.unsqueeze(-1)).min(1).values
            return torch.where(asked, tau, torch.full_like(tau, -torch.inf))

        valid = self.valid[flat] if allowed is None else self.valid[flat] & allowed
        if first is None:
            return bounded(valid)
        steepest = torch.nn.functional.one_hot(first, valid.shape[1]).bool() & valid
        tau = bounded(steepest)
        top = corners[0][flat].max(-1).values
        return torch.maximum(tau, bounded(valid & ~steepest & (tau.max(-1).values < top).unsqueeze(-1)))

    def _pieces(self, before_all: Tensor, after_all: Tensor, flat: Tensor, multipliers: Tensor, asked: Tensor,
                needed: Tensor | None = None) -> Iterator[tuple[Tensor, Tensor, int, Tensor, Tensor]]:
        """``(rows, cols, part, near, M)`` per part ``part`` of the cells (:attr:`parts`), one row per cell
        ``flat[rows]``, control ``cols`` and cell ``c'`` (flat index ``near``) the part's states can end in (a cell
        and control on as many rows as it has such ``c'``), for the pairs ``asked`` ``(S, U)`` bool marks (valid
        ones): ``M`` ``(R, K)`` the bound of ``V'(y) - lambda V(x)`` over those ends (``before_all``,
        ``after_all``: ``V``'s and ``V'``'s corner values per cell, :meth:`CellGrid.corner_values`), on chunks of
        the pairs that keep the work arrays near :data:`CHUNK_ELEMENTS`; with ``needed`` ``(C,)`` bool, only the
        cells ``c'`` it marks.

        Per part and cell ``c'`` (at ``o`` cells from ``c``): the ends in ``c'`` come from the sub-box of the part
        that ``c' - D`` meets, with ``D`` in the part's displacement box cut to ``c' - part``; there ``V'(x + D)``
        is ``c'``'s multilinear polynomial, so ``V'(x + D) - lambda V(x)`` is multilinear in ``x`` for a fixed
        ``D`` and in ``D`` for a fixed ``x``, and its greatest value is at a vertex of the sub-box and one of the
        cut box (exact, not first order: the change over time and the motion stay correlated state by state).
        With ``lambda = 0`` it is also at most ``c'``'s greatest corner."""
        cells, n = self.cells, self.cells.ndim
        h = torch.tensor(cells.spacings, dtype=torch.float64)
        greatest = after_all.max(-1).values
        at_zero = multipliers == 0
        steps = torch.tensor(list(itertools.product(*(range(-r, r + 1) for r in self.radius))), dtype=torch.int64)
        offsets = steps.to(torch.float64)  # (Q, n): every cell c' a step can end in, from c
        pair_rows, pair_cols = asked.nonzero(as_tuple=True)  # the (cell, control) pairs to bound
        size = max(1, CHUNK_ELEMENTS // (4 ** n * n * offsets.shape[0]))
        for first in range(0, pair_rows.numel(), size):
            rows_in, cols_in = pair_rows[first:first + size], pair_cols[first:first + size]
            chunk = flat[rows_in]
            before_chunk = before_all[chunk]
            for part, (low, high) in enumerate(self.parts):
                dlo, dhi = self.part_move_lo[chunk, part, cols_in], self.part_move_hi[chunk, part, cols_in]
                a = torch.maximum(dlo, ((offsets - high) * h).unsqueeze(1))  # (Q, pairs, n)
                b = torch.minimum(dhi, ((offsets + 1 - low) * h).unsqueeze(1))
                which, pair = (a <= b).all(-1).nonzero(as_tuple=True)
                near = neighbours(cells, chunk[pair], steps[which])
                inside = near < greatest.numel()  # a valid sweep ends beyond a face only on it, in the cell itself
                if needed is not None:
                    inside &= needed[near.clamp(max=greatest.numel() - 1)]
                which, pair, near = which[inside], pair[inside], near[inside]
                if not pair.numel():
                    continue
                o, count = offsets[which], pair.numel()  # (R, n)
                a, b = a[which, pair] / h, b[which, pair] / h  # the cut box, in cells
                sub = torch.stack([torch.maximum(o - b, low), torch.minimum(o + 1 - a, high)], -1)  # (R, n, 2)
                before = multilinear_grid(before_chunk[pair], sub).reshape(count, -1)  # at the sub-box's vertices
                # every vertex of the sub-box plus every vertex of the cut box, in c''s units: per dim the four
                # sums (sub-box bit, cut-box bit), a product grid of 4^n ends
                ends = (sub.unsqueeze(-1) + torch.stack([a, b], -1).unsqueeze(-2) - o[..., None, None]).flatten(-2)
                after = multilinear_grid(after_all[near], ends).reshape(count, *([2, 2] * n))
                for dim in range(2 * n, 1, -2):  # the greatest over the cut box's bits (faster than one amax)
                    after = torch.maximum(after.select(dim, 0), after.select(dim, 1))
                after = after.reshape(count, -1)
                best = (after.unsqueeze(1) - multiplied(multipliers, before)).amax(-1)  # then over the sub-box
                best[:, at_zero] = torch.minimum(best[:, at_zero], greatest[near].unsqueeze(-1))
                yield rows_in[pair], cols_in[pair], part, near, best

    def descent(self, gradients: tuple[Tensor, Tensor]) -> Tensor:
        """``(C,)`` each cell's candidate that lowers ``V'`` fastest by the midpoint of its gradient ranges
        (``gradients``, :meth:`CellGrid.gradient_ranges`; ``min_u p . G_u u``): the control of a cell from which
        every control is proven."""
        glo, ghi = gradients
        slope = (0.5 * (glo + ghi)).reshape(-1, self.cells.ndim)
        return (slope @ self.input_matrix @ self.controls.T).argmin(-1)
