"""The proof's own certificate values (``proof.certificate=held``): a robust dynamic programme of held steps on
the grid's nodes, with the proof's candidate controls and held step (:class:`HeldStepValues`).

Backwards from the end of the finish window, on the nodes ``x`` of the problem's grid::

    finish, end of its window:  W(x) = V_gamma(x) - l(x)                  (l: I_M's levels around x)
    finish, a step earlier:     W(x) = min(V_gamma(x) - l(x), S(W')(x))
    chain_i, at its deadline:   W(x) = max(W_next(x), r_i(x))            (W_next: the next value at its start)
    chain_i, a step earlier:    W(x) = S(W')(x)
    S(W')(x) = max(min_u max_d W'(phi(x, u, d)), -phi_O(x))

with ``phi(x, u, d)`` the flow over one held step with ``u`` and ``d`` held (RK4 substeps), ``u`` over the
candidate controls, ``d`` over the corners of the disturbance box, ``W'`` interpolated multilinearly (an end
off the grid counts as :attr:`HeldStepProgramme.ceiling`), ``phi_O`` the signed distance of the forever obstacle
and of each obstacle whose window the step meets. These are the values of the controller class the proof
certifies (held candidate controls), so along a cell's best control they rise only by what interpolation and
one control per cell cost; robust mode's grid values also carry the scheme's smoothing of their bends, which
makes them rise along every held control there. Nothing rests on them: the sweep checks them as it checks any
values (a poor value proves less, never a wrong state).
"""

from __future__ import annotations

import torch
from torch import Tensor

from neural_ras.problem import Problem

RK4_SUBSTEPS = 4
"""RK4 substeps of a held step's flow (the values only guide the proof: their accuracy is not relied on)."""


def held_flow(problem: Problem, states: Tensor, control: Tensor, disturbance: Tensor, seconds: float) -> Tensor:
    """``states`` ``(N, n)`` moved ``seconds`` with ``control`` ``(m,)`` and ``disturbance`` ``(k,)`` held (or
    one per state, ``(N, m)`` and ``(N, k)``; :data:`RK4_SUBSTEPS` RK4 steps), periodic coordinates wrapped."""
    dynamics = problem.dynamics
    u, d = control.expand(states.shape[0], -1), disturbance.expand(states.shape[0], -1)
    x = states
    for _ in range(RK4_SUBSTEPS):
        x = dynamics.rk4_step(x, u, d, seconds / RK4_SUBSTEPS)
    return problem.grid.wrap(x)


def disturbance_corners(problem: Problem) -> Tensor:
    """``(2^k, k)`` float64: the corners of the disturbance box (one empty row without a disturbance)."""
    dynamics = problem.dynamics
    if not dynamics.disturbance_dim:
        return torch.zeros(1, 0, dtype=torch.float64)
    box = zip(dynamics.disturbance_lo, dynamics.disturbance_hi)
    sides = [torch.tensor([a, b], dtype=torch.float64) for a, b in box]
    return torch.cartesian_prod(*sides).reshape(-1, dynamics.disturbance_dim)


def programme_bytes(problem: Problem, controls: int) -> int:
    """The bytes of :class:`HeldStepProgramme`'s interpolation stencil (``2^n`` indices and weights per node,
    control and disturbance corner)."""
    ends = problem.grid.num_nodes * controls * 2 ** problem.dynamics.disturbance_dim
    return ends * 2 ** problem.grid.ndim * 16


class HeldStepProgramme:
    """One held step of the programme (module docstring) on ``problem``'s nodes: the ends of every node under
    every control of ``controls`` ``(U, m)`` and disturbance corner, interpolated by one stencil built once;
    ``ceiling`` stands for an end off the grid, ``obstacle_distance`` (per windowed obstacle) and
    ``forever_distance`` are the obstacles' signed distances at the nodes ``(*grid.shape)``."""

    def __init__(self, problem: Problem, controls: Tensor, delta: float, ceiling: float,
                 obstacle_distance: list[Tensor], forever_distance: Tensor | None) -> None:
        self.problem, self.delta, self.ceiling = problem, delta, ceiling
        self.obstacle_distance, self.forever_distance = obstacle_distance, forever_distance
        grid = problem.grid
        nodes = grid.states(dtype=torch.float64).reshape(-1, grid.ndim)
        corners = disturbance_corners(problem)
        ends = [held_flow(problem, nodes, u, d, delta) for u in controls for d in corners]
        self.shape = (controls.shape[0], corners.shape[0], nodes.shape[0])
        self.stencil = grid.stencil(torch.cat(ends), torch.float64)

    def step(self, after: Tensor, s: float) -> Tensor:
        """``S(W')`` (module docstring) for ``W'`` ``after`` ``(*grid.shape)`` at the end of the step from forward
        time ``s``."""
        grid = self.problem.grid
        ends = grid.gather(after.reshape(-1, 1), self.stencil).reshape(self.shape)
        out = torch.nan_to_num(ends, nan=self.ceiling).max(1).values.min(0).values.reshape(grid.shape)
        if self.forever_distance is not None:
            out = torch.maximum(out, -self.forever_distance)
        times = self.problem.avoid_times
        for j, distance in enumerate(self.obstacle_distance):
            if s < times[j + 1] and s + self.delta > times[j]:
                out = torch.maximum(out, -distance)
        return out


class HeldStepValues:
    """One value of the programme (``finish`` or ``chain_i``) as the sweep reads it: :meth:`frame` at the value
    times of its held steps, asked backwards from its deadline (the last two frames kept).

    Args:
        programme: the held step.
        name: the value's name.
        window: ``(start, deadline)`` its forward-time window.
        terminal: a callable giving its node values at its deadline (asked once, when first needed).
        im_term: ``V_gamma - l`` on the nodes for ``finish`` (None for ``chain_i``).
    """

    storage_error = 0.0

    def __init__(self, programme: HeldStepProgramme, name: str, window: tuple[float, float], terminal,
                 im_term: Tensor | None) -> None:
        self.programme, self.name, self.window = programme, name, window
        self.terminal, self.im_term = terminal, im_term
        self.meta = {"name": name, "certificate": "held"}
        self.frames: dict[int, Tensor] = {}

    def frame(self, t: float) -> Tensor:
        """Node values ``(*grid.shape)`` at value time ``t`` (a held step's start, ``-j delta``); a ValueError for a
        frame more than one step earlier than the last one computed, or later than the last two."""
        delta = self.programme.delta
        j = round(-t / delta)
        if abs(-t / delta - j) > 1e-6 or j < 0:
            raise ValueError(f"{self.name}'s held-step values are kept at -k * {delta:g} s; t = {t} is not one")
        if j in self.frames:
            return self.frames[j]
        newest = max(self.frames, default=-1)
        if j != newest + 1:
            raise ValueError(f"{self.name}'s held-step values are computed backwards, a step at a time: frame {j} "
                             f"was asked after frame {newest}")
        if j == 0:
            nodes = self.terminal()
        else:
            start = self.window[1] - j * delta
            nodes = self.programme.step(self.frames[newest], start)
            if self.im_term is not None:
                nodes = torch.minimum(nodes, self.im_term)
        self.frames = {k: v for k, v in self.frames.items() if k == newest}
        self.frames[j] = nodes
        return nodes


def held_values(problem: Problem, controls: Tensor, delta: float, rclvf: Tensor, im_levels: Tensor | float
                ) -> tuple[dict[str, HeldStepValues], float]:
    """``(values, ceiling)``: the programme's ``finish`` and ``chain_i`` (module docstring) from the R-CLVF's node
    values ``rclvf`` and ``I_M``'s levels (``l`` at each node, or one for all), and what an end off the grid
    counts as, a bound of their magnitude (every frame is a min, max or convex combination of the fields it is
    built from and of it; for the proof's float margin)."""
    grid = problem.grid
    nodes = grid.states(dtype=torch.float64).reshape(-1, grid.ndim)
    im_term = rclvf - im_levels
    targets = [target.target_function(nodes).reshape(grid.shape) for target in problem.targets]
    obstacles = [obstacle.signed_distance(nodes).reshape(grid.shape) for obstacle in problem.obstacles]
    forever = problem.forever_obstacle
    forever_distance = None if forever is None else forever.signed_distance(nodes).reshape(grid.shape)
    fields = [im_term, *targets, *obstacles, *([] if forever_distance is None else [forever_distance])]
    ceiling = 1.0 + max(float(field.abs().max()) for field in fields)
    programme = HeldStepProgramme(problem, controls, delta, ceiling, obstacles, forever_distance)
    values: dict[str, HeldStepValues] = {}
    finish_window = problem.value_window("finish")
    values["finish"] = HeldStepValues(programme, "finish", finish_window, lambda: im_term, im_term)
    after = values["finish"]
    for i in range(problem.num_targets, 0, -1):
        window = problem.value_window(f"chain_{i}")

        def terminal(after=after, target=targets[i - 1]) -> Tensor:
            start, deadline = after.window
            return torch.maximum(after.frame(start - deadline), target)

        values[f"chain_{i}"] = HeldStepValues(programme, f"chain_{i}", window, terminal, None)
        after = values[f"chain_{i}"]
    return values, ceiling
