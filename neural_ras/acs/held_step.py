"""Held-step margins: how much a grid value can rise, beyond its first-order prediction, over one
sample-and-hold step under any disturbance signal.

A half-space ``a(x) . u <= b(x)`` of a value ``V`` holds at the start ``x`` of a step: with the level
form it says ``V + delta * phi(x, t, u) <= -level_margin``, ``phi = max_d (dV/dt + g . v)`` the worst
first-order rate, ``g`` the (interpolated node) gradient at ``x`` and ``v = f + G_u u + G_d d``. The
control is then held for ``delta`` seconds while the state moves and the disturbance does what it
likes, so the paper's argument covers the step's start only. The grid value (multilinear
interpolation of node values, linear in time between frames) rises over the step by at most

    ``delta * phi + delta * kappa``, with
    ``kappa = sum_i c_i alpha_i h_i / 2 + delta * (sum_i c_i alpha_i^2 / 2 + sum_{i<j} |m_ij| alpha_i alpha_j
    + sum_i (|g_i| J_i + |D_i T| alpha_i + |dg_i/dt| alpha_i) / 2)``

for every measurable disturbance signal, where over the points and frames the step can reach:
``c_i`` is the largest positive (convex) second difference of ``V`` along dim ``i``, ``m_ij`` the
largest mixed difference, ``alpha_i`` the speed bound, ``J_i`` bounds how fast ``v_i`` can change
along the step, ``D_i T`` is the spatial difference of ``T = dV/dt`` and ``dg_i/dt`` the gradient's
change between frames. The first term is the gap between the interpolant's cell slopes and the
interpolated central differences the ACS uses, the others are second order. Only *convex*
curvature raises ``V`` beyond a supergradient's prediction: reach and avoid values are semiconcave
(their kinks are concave, of the ``min`` kind), so their margins stay small where the paper's
first-order argument is nearly right and large only near convex kinks (a target's boundary, the
``max`` of a chained target). A step that crosses a frame adds ``delta`` times the largest increase of
``T`` between the two intervals.

Lowering the level-form ``b`` by ``kappa`` therefore keeps ``V(end) <= -level_margin`` under every
disturbance signal, and ``w_sup = delta * sup(sum_i |D_i V| alpha_i + |T|)`` bounds ``V``'s change in one
step, so a state below ``-(w_sup + delta kappa)`` cannot rise above ``-delta kappa`` within it whatever
the control.

What this assumes: the value is the grid's interpolation as stored (sound for the grid values, not
for the true value between nodes: their difference is the grid's own error); the state stays in the
box of half-width ``alpha^max_d delta`` (``alpha`` bounds every control and disturbance); second
differences bound the curvature of the interpolant along a path (they are its kinks between cells);
the held step's RK4 integration error is negligible (RK4 is exact for the double integrator).

The bounds are node fields, max-pooled over a window of ``ceil(alpha^max_d delta / h_d) + 1`` cells per
dimension (the extra cell covers the interpolation stencil of any point of the box), computed per
frame on demand; a :class:`HeldStepCache` keeps them for the re-runs of the falsification gate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import torch
from torch import Tensor

from neural_ras.acs.held_step_fields import FrameFields, Geometry
from neural_ras.domain import Grid, StencilCache
from neural_ras.dynamics import ControlAffineDynamics
from neural_ras.grid.storage import DEFAULT_STORAGE
from neural_ras.grid.value_function import GridValueFunction
from neural_ras.runtime import DEFAULT_RUNTIME, Runtime

FRAME_CACHE = 3
"""Pooled frames kept per value: Algorithm 1 reads the frames in time order, a held step at most three."""
STORE_BYTES = DEFAULT_STORAGE.held_step_bytes
"""What a :class:`HeldStepCache` keeps of pooled frames for the runs after the first, at most (bytes)."""


def step_cells(grid: Grid, speed: Tensor, delta: float) -> list[float]:
    """Per dimension, the most grid cells a held step of ``delta`` seconds can carry a state: the largest
    speed bound ``speed`` ``(*shape, n)`` (the dynamics' ``max_speed`` at the grid's nodes) times ``delta``,
    over the spacing."""
    alpha = speed.reshape(-1, grid.ndim).amax(0)
    return [float(alpha[d]) * delta / grid.spacings[d] for d in range(grid.ndim)]


@dataclass
class StepVariation:
    """:class:`HeldStepBound`'s bounds at ``N`` states: ``first`` ``(N,)`` the first-order part of
    ``kappa``; ``second`` ``(N,)`` its second-order part without the velocity term; ``velocity`` ``(N, n)``
    (``J_i / 2``, to be weighted by ``|g_i|``); ``w_sup`` ``(N,)``; ``delta`` the step."""

    first: Tensor
    second: Tensor
    velocity: Tensor
    w_sup: Tensor
    delta: float

    def kappa(self, grad: Tensor) -> Tensor:
        """``kappa`` ``(N,)`` given the interpolated gradient ``g(x)`` ``(N, n)`` the half-space uses."""
        return self.first + self.delta * (self.second + (grad.abs() * self.velocity).sum(-1))


class HeldStepBound:
    """The held-step bounds of one grid value (see the module docstring), at any states and value time.

    Args:
        value: the grid value function.
        dynamics: the system (its node fields ``f``, ``G_u``, ``G_d`` and speed bound).
        delta: the held step in seconds.
        cache: where pooled frames are kept for later runs (None: only the last ``FRAME_CACHE``).
        runtime: the frame fields' compile policy and cache folder (:class:`FrameFields`).
    """

    def __init__(
        self,
        value: GridValueFunction,
        dynamics: ControlAffineDynamics,
        delta: float,
        cache: HeldStepCache | None = None,
        runtime: Runtime = DEFAULT_RUNTIME,
    ) -> None:
        if not delta > 0:
            raise ValueError(f"delta must be > 0, got {delta}")
        self.value = value
        self.dynamics = dynamics
        self.delta = float(delta)
        self._cache = cache
        self._kept: dict[int, tuple[Tensor, Tensor, Tensor]] = {}
        grid = value.grid
        nodes = grid.states(dtype=value.dtype, device=value.device)
        speed = dynamics.max_speed(nodes)
        self.widths = tuple(math.ceil(cells - 1e-9) + 1 for cells in step_cells(grid, speed, self.delta))
        self.geometry = Geometry(grid.spacings, tuple(grid.is_periodic(d) for d in range(grid.ndim)), self.widths)
        self._runtime = runtime
        self._fields: FrameFields | None = None
        self._alpha = self.geometry.pool(speed.movedim(-1, 0))
        self._velocity = 0.5 * self._velocity_rate(dynamics, nodes)
        self._recent = lru_cache(maxsize=FRAME_CACHE)(self._computed)
        self._last: tuple[tuple[int, int, bool], Tensor] | None = None

    def _velocity_rate(self, dynamics: ControlAffineDynamics, nodes: Tensor) -> Tensor:
        """``(n, *shape)``: ``J_i``, how fast ``v_i`` can change along a held step: the slopes of ``f_i`` and of
        each input column entry times that input's bound, weighted by the speed bound."""
        like = nodes.reshape(-1, nodes.shape[-1])[:1]
        parts = [dynamics.drift(nodes)]
        u_mag = torch.maximum(*(b.abs() for b in dynamics.box("control", like)))
        g_u = dynamics.control_matrix(nodes)
        parts += [g_u[..., j] * u_mag[j] for j in range(g_u.shape[-1])]
        if dynamics.disturbance_dim:
            d_mag = torch.maximum(*(b.abs() for b in dynamics.box("disturbance", like)))
            g_d = dynamics.disturbance_matrix(nodes)
            parts += [g_d[..., j] * d_mag[j] for j in range(g_d.shape[-1])]
        alpha = self._alpha.movedim(0, -1)
        total = torch.zeros_like(nodes).movedim(-1, 0)
        for part in parts:
            for i in range(nodes.shape[-1]):
                slopes = self.geometry.pool(self.geometry.slopes(part[..., i]))  # (n, *shape)
                total[i] = total[i] + (slopes.movedim(0, -1) * alpha).sum(-1)
        return total

    def _pooled(self, k: int) -> tuple[Tensor, Tensor, Tensor]:
        """Frame ``k``'s pooled fields (:meth:`_frame`), kept or recent ones reused."""
        kept = self._kept.get(k)
        return kept if kept is not None else self._recent(k)

    def _computed(self, k: int) -> tuple[Tensor, Tensor, Tensor]:
        """:meth:`_frame`, kept for later runs while the cache's byte budget lasts."""
        frame = self._frame(k)
        if self._cache is not None and self._cache.reserve(sum(t.numel() * t.element_size() for t in frame)):
            self._kept[k] = frame
        return frame

    def _frame(self, k: int) -> tuple[Tensor, Tensor, Tensor]:
        """Frame ``k``'s pooled ``(first, second, extra)`` node fields (:func:`frame_fields`): ``first``
        ``sum_i c_i alpha_i h_i / 2``, ``second`` the second-order part, ``extra`` ``(2, *shape)``: the largest
        rise of ``T`` into the next interval and ``sum_i |D_i V| alpha_i + |T|`` (for ``w_sup``)."""
        value = self.value
        times = value.frame_times
        current = value.packed_at(k)
        following, after = current, current
        dt, dt_next = current.new_ones(()), current.new_ones(())
        if k + 1 < len(times):
            following = after = value.packed_at(k + 1)
            dt = current.new_tensor(times[k + 1] - times[k])
            if k + 2 < len(times):
                after = value.packed_at(k + 2)
                dt_next = current.new_tensor(times[k + 2] - times[k + 1])
        if self._fields is None:
            self._fields = FrameFields(self.geometry, current, self._alpha, len(times), self._runtime)
        # three distinct tensors always (a compiled graph guards on which arguments alias)
        following = following.clone() if following is current else following
        after = after.clone() if after is following or after is current else after
        fields = self._fields(current, following, after, dt, dt_next, self._alpha)
        return fields[0], fields[1], fields[2:]

    def _rows(self, first_frame: int, last_frame: int, crossing: bool) -> Tensor:
        """Node rows ``(num_nodes, n + 3)`` over frames ``first_frame..last_frame``: first-order part (with the
        frame-crossing term when ``crossing``), second-order part, ``J / 2`` (``n``) and the ``w_sup`` rate."""
        key = (first_frame, last_frame, crossing)
        if self._last is not None and self._last[0] == key:
            return self._last[1]
        first, second, extra = self._pooled(first_frame)
        for k in range(first_frame + 1, last_frame + 1):
            f, s, e = self._pooled(k)
            first, second, extra = torch.maximum(first, f), torch.maximum(second, s), torch.maximum(extra, e)
        if crossing:
            first = first + extra[0]
        grid = self.value.grid
        rows = torch.cat(
            [first.unsqueeze(0), second.unsqueeze(0), self._velocity, extra[1:]], dim=0
        ).movedim(0, -1).reshape(grid.num_nodes, grid.ndim + 3)
        self._last = (key, rows)
        return rows

    def variation(self, states: Tensor, t: float, stencils: StencilCache | None = None) -> StepVariation:
        """The bounds at ``states`` ``(N, n)`` for the step from value time ``t`` to ``t + delta`` (NaN rows
        off the grid; ``stencils``: the caller's stencil cache for the states)."""
        value = self.value
        start, end = value.bracket(t), value.bracket(min(t + self.delta, 0.0))
        first_frame = start[0]
        last_frame = max(first_frame, end[1] if end[2] > 0 else end[0])
        crossing = len(value.frame_times) > 1 and end[0] > start[0] and end[2] > 1e-9
        rows = self._rows(first_frame, last_frame, crossing)
        x = states.to(dtype=value.dtype, device=value.device)
        grid = value.grid
        stencil = grid.stencil(x, value.dtype) if stencils is None else stencils.stencil(grid, x, value.dtype)
        g = value.grid.gather(rows, stencil).to(states)
        n = value.grid.ndim
        return StepVariation(g[:, 0], g[:, 1], g[:, 2 : 2 + n], self.delta * g[:, 2 + n], self.delta)


class HeldStepCache:
    """Held-step bounds kept across runs on the same values (the falsification gate re-runs the accepted
    states under its adversaries and scenario signals): a bound is reused for the very value object,
    dynamics and step it was built for, and keeps its pooled frames up to ``budget_bytes`` in all (the
    first frames in time order; the rest are recomputed in each run).

    Args:
        budget_bytes: the pooled frames kept, at most, over every bound of the cache.
        runtime: the compile policy and cache folder of the bounds' frame fields.
    """

    def __init__(self, budget_bytes: int = STORE_BYTES, runtime: Runtime = DEFAULT_RUNTIME) -> None:
        self.budget_bytes = int(budget_bytes)
        self.runtime = runtime
        self.used_bytes = 0
        self._bounds: dict[tuple[int, int, float], HeldStepBound] = {}

    def bound(self, value: GridValueFunction, dynamics: ControlAffineDynamics, delta: float) -> HeldStepBound:
        """The held-step bound of ``value`` (built on first use; the cache holds the value, so its id is
        not reused while it is here)."""
        key = (id(value), id(dynamics), float(delta))
        if key not in self._bounds:
            self._bounds[key] = HeldStepBound(value, dynamics, delta, cache=self, runtime=self.runtime)
        return self._bounds[key]

    def reserve(self, nbytes: int) -> bool:
        """Whether ``nbytes`` more fit the budget (and count them when they do)."""
        if self.used_bytes + nbytes > self.budget_bytes:
            return False
        self.used_bytes += nbytes
        return True
