"""An independent replay of Algorithm 1's recorded trajectories: the exact flow of a held control and
each RK4 sub-step's disturbance in closed form (numpy, no code shared with ``neural_ras.propagation``),
the problem's sets restated in numpy, and the real constraints checked on the replayed path, densely between frames.

Conventions as in neural_ras: states ``(..., n)``; a target is ``{r <= 0}``, an obstacle ``{c > 0}``
(a point on its boundary is clear); forward time ``s >= 0``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from neural_ras.propagation import Reason, Trajectory

Flow = Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray], np.ndarray]
"""``flow(x (N, n), u (N, m), d (N, k), tau (S,)) -> (N, S, n)``: the states ``tau`` seconds after ``x``
under the held ``u`` and ``d``."""
SetFunction = Callable[[np.ndarray], np.ndarray]
"""``(..., n) -> (...)``."""


def double_integrator_flow(x: np.ndarray, u: np.ndarray, d: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """``x1' = x2 + d``, ``x2' = u`` with ``u``, ``d`` held: ``x1 + (x2 + d) tau + u tau^2 / 2``, ``x2 + u tau``."""
    velocity = x[:, 1:2] + (d[:, 0:1] if d.size else 0.0)
    control = u[:, 0:1]
    return np.stack([x[:, 0:1] + velocity * tau + 0.5 * control * tau**2, x[:, 1:2] + control * tau], -1)


def dubins_flow(speed: float) -> Flow:
    """The Dubins car ``(v cos x3 + d1, v sin x3 + d2, u)`` with ``u``, ``d`` held, in closed form: the
    heading turns at ``u``, the position moves along the arc (``sin`` differences written with
    ``sinc`` so that ``u -> 0`` gives the straight line without cancellation)."""

    def flow(x: np.ndarray, u: np.ndarray, d: np.ndarray, tau: np.ndarray) -> np.ndarray:
        half = 0.5 * u[:, 0:1] * tau
        mid = x[:, 2:3] + half
        arc = speed * tau * np.sinc(half / np.pi)  # np.sinc(z) = sin(pi z) / (pi z)
        drift = d if d.size else np.zeros((x.shape[0], 2))
        return np.stack(
            [
                x[:, 0:1] + arc * np.cos(mid) + drift[:, 0:1] * tau,
                x[:, 1:2] + arc * np.sin(mid) + drift[:, 1:2] * tau,
                x[:, 2:3] + 2 * half,
            ],
            -1,
        )

    return flow


def ball(center: Sequence[float], radius: float, dims: Sequence[int] | None = None) -> SetFunction:
    """``||x[dims] - center|| - radius`` (``dims`` default: all)."""
    center_array = np.asarray(center, dtype=float)

    def distance(x: np.ndarray) -> np.ndarray:
        picked = x if dims is None else x[..., list(dims)]
        return np.linalg.norm(picked - center_array, axis=-1) - radius

    return distance


def box_obstacle(lo: Sequence[float], hi: Sequence[float], dims: Sequence[int]) -> SetFunction:
    """``c > 0`` exactly inside the open box ``lo < x[dims] < hi`` (``c`` = depth below the nearest face)."""
    lo_array, hi_array = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)

    def depth(x: np.ndarray) -> np.ndarray:
        picked = x[..., list(dims)]
        return np.minimum(picked - lo_array, hi_array - picked).min(-1)

    return depth


@dataclass
class Spec:
    """A problem restated independently: its flow, targets ``r_i`` with deadlines ``t_{r,i}`` and its
    forever obstacle ``c`` (the test problems have no windowed obstacle)."""

    flow: Flow
    targets: Sequence[SetFunction]
    deadlines: Sequence[float]
    forever_obstacle: SetFunction


@dataclass
class Replay:
    """Trajectories replayed open loop from their initial states, padded with NaN past their ends.

    Attributes:
        starts: ``(N, K + 1, n)`` the states at the step starts (and the end).
        depth: ``(N, K)`` the largest forever-obstacle function ``c`` over ``samples`` evenly spaced
            times of each step, both ends included (``> 0``: the step entered the obstacle).
        steps: ``(N,)`` each trajectory's number of steps.
    """

    starts: np.ndarray
    depth: np.ndarray
    steps: np.ndarray


def replay(spec: Spec, trajectories: Sequence[Trajectory], *, delta: float, samples: int = 65) -> Replay:
    """Apply each trajectory's held controls and disturbances from its initial state, all at once."""
    steps = np.array([tr.controls.shape[0] for tr in trajectories])
    longest = int(steps.max())
    x = np.stack([tr.states[0].numpy() for tr in trajectories])
    controls, disturbances = (
        np.stack([_padded(getattr(tr, field).numpy(), longest) for tr in trajectories])
        for field in ("controls", "disturbances")
    )
    substeps = disturbances.shape[2]
    tau = np.linspace(0.0, delta / substeps, max(2, samples // substeps))
    starts = np.full((len(trajectories), longest + 1, x.shape[1]), np.nan)
    depth = np.full((len(trajectories), longest), -np.inf)
    starts[:, 0] = x
    for k in range(longest):
        live = steps > k
        for j in range(substeps):
            path = spec.flow(x[live], controls[live, k], disturbances[live, k, j], tau)
            depth[live, k] = np.maximum(depth[live, k], spec.forever_obstacle(path).max(-1))
            x[live] = path[:, -1]
        starts[live, k + 1] = x[live]
    return Replay(starts, depth, steps)


def _padded(rows: np.ndarray, length: int) -> np.ndarray:
    """``rows`` ``(K, ...)`` padded with zeros to ``(length, ...)``."""
    return np.concatenate([rows, np.zeros((length - rows.shape[0], *rows.shape[1:]))])


def step_at(time: float, delta: float) -> int:
    """The step count of a forward time (a multiple of ``delta``)."""
    return round(time / delta)


def violations(spec: Spec, trajectory: Trajectory, path: Replay, row: int, *, delta: float) -> list[str]:
    """What the replay (row ``row`` of ``path``) contradicts in one trajectory's outcome (empty: sound):
    an obstacle entered before the removal, a removal for a hit or a miss that is not there, a deadline
    passed outside its target, an acceptance before the last deadline."""
    steps, end = int(path.steps[row]), step_at(trajectory.end_time, delta)
    reason = trajectory.reason
    depth = path.depth[row, :steps]
    hit = reason == Reason.HIT_OBSTACLE
    found = [f"c = {depth[k]:.3g} > 0 in step {k}" for k in np.flatnonzero(depth[: steps - 1 if hit else steps] > 0)]
    if hit and not depth[-1] > 0:
        found.append(f"removed for a hit in step {steps - 1}, where c <= {depth[-1]:.3g}")
    last = end - 1 if reason == Reason.LEFT_GRID else end  # leaving the grid is coded before a miss
    for target, deadline in zip(spec.targets, spec.deadlines):
        k = step_at(deadline, delta)
        if k > last:
            break
        r = float(target(path.starts[row, k]))
        reported = reason == Reason.MISSED_TARGET and k == end
        if reported != (r > 0):
            found.append(f"r = {r:.3g} at the deadline {deadline} s (reported missed: {reported})")
    if reason == Reason.ACCEPTED and (steps != end or end < step_at(spec.deadlines[-1], delta)):
        found.append(f"accepted at {trajectory.end_time} s after {steps} steps")
    return found
