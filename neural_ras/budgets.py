"""What a run will ask of the machine, estimated before it allocates or starts, and the bounds beyond which
the tools refuse it (:func:`check_memory`, :func:`check_steps`).

Every estimate is an upper bound of the order of what the code allocates (measured with ``resource``'s
peak resident size on small cases: ``tests/test_budgets.py``), in bytes of float64 (:data:`WORD`) unless
it says otherwise; each function's docstring states its formula. ``F`` is a value's frames, ``N`` the
grid's nodes, ``n`` the state dimension, ``m`` the control's, ``k`` the disturbance's.

The memory bound is a number the caller passes (``Runtime.memory_limit``; the command-line tools fill it
with the machine's available memory when it starts), so the library never depends on how busy the
machine is. The step bounds are constants: :data:`MAX_STEPS` sample-and-hold steps of Algorithm 1 and
:data:`MAX_TRAINING_POINTS` collocation points of a training (``trainer.max_steps x sampler.batch_size``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from neural_ras.problem import Problem
from neural_ras.value import STATIONARY_KINDS

WORD = 8
"""Bytes of a float64 (and of an int64)."""
MAX_STEPS = 1_000_000
"""Sample-and-hold steps of one Algorithm 1 run above this are refused (the shipped problems take at most a
few thousand; a step costs at least a millisecond, so this is over a quarter of an hour of steps alone)."""
MAX_TRAINING_POINTS = 10**10
"""Collocation points of one training (``trainer.max_steps x sampler.batch_size``) above this are refused:
40 times the largest shipped experiment (30000 steps of 8192 points)."""
SOLVER_WORK = 16
"""Node fields (of ``n + 1`` words each) a grid solve keeps beside its frames: the stage's derivatives,
fluxes and the TVD-RK stages."""


def value_frames(problem: Problem, name: str) -> int:
    """The frames ``F`` of value ``name`` of ``problem``: 1 for a stationary value; ``ceil(T / frame_dt) + 1``
    for a value of horizon ``T`` (a chained value's window, ``finish``'s at ``finish_frame_step``)."""
    parsed = problem.check_value_name(name, allow_reach_avoid=True)
    if problem.value_kind(parsed) in STATIONARY_KINDS:
        return 1
    step = problem.frame_dt
    if parsed.family == "reach":
        horizon = problem.reach_horizon(parsed.index)
    elif parsed.family == "avoid":
        horizon = problem.avoid_horizon(parsed.index)
    elif parsed.family == "reach_avoid":
        horizon = problem.reach_horizon(1)
    else:
        lo, hi = problem.value_window(parsed)
        horizon = hi - lo
        step = problem.finish_frame_step if parsed.family == "finish" else step
    return max(1, math.ceil(horizon / step - 1e-9)) + 1


def value_bytes(frames: int, nodes: int, n: int, word: int = WORD, gradients: bool = False,
                cached_frames: int = 0) -> int:
    """A grid value held in memory: ``F x N x word`` node values (``word`` bytes each), or with every frame's
    gradients stored ``F x N x (n + 1) x 8``; plus ``cached_frames x N x (n + 1) x 8`` of frames packed when
    read (:class:`~neural_ras.grid.storage.ValueStorage`)."""
    kept = frames * nodes * (n + 1) * WORD if gradients else frames * nodes * word
    return kept + cached_frames * nodes * (n + 1) * WORD


def solve_bytes(frames: int, nodes: int, n: int, gradients: bool = False) -> int:
    """The peak of a grid solve or of reading a value file: ``F x N x 2 x 8`` (the frames and their stacked
    copy), with gradients stored ``F x N x (2n + 3) x 8`` (``n`` gradients and the packed result too), plus
    :data:`SOLVER_WORK` ``x N x (n + 1) x 8`` of working fields."""
    per_node = 2 * n + 3 if gradients else 2
    return frames * nodes * per_node * WORD + SOLVER_WORK * nodes * (n + 1) * WORD


def row_bytes(n: int, m: int, k: int, values: int, substeps: int) -> int:
    """One row (a candidate and control draw) of Algorithm 1's batch, at its widest:
    ``(16 + V (2^n + 2(n + 1) + m + 4) + 4 substeps (n + k)) x 8`` for ``V`` values (a stencil's corners, the
    packed value and gradient of two frames, the half-space, the RK4 stages and the row's bookkeeping)."""
    return (16 + values * (2**n + 2 * (n + 1) + m + 4) + 4 * substeps * (n + k)) * WORD


def held_step_bytes(frames_kept: int, nodes: int, n: int, values: int, store: int = 0) -> int:
    """Robust mode's held-step bounds: ``frames_kept`` pooled frames per value, each of
    ``3 + 2n + n(n - 1)/2`` node channels while it is made (the second and mixed differences, slopes and rates
    before pooling), and ``store`` bytes kept for the gate's re-runs:
    ``V x frames_kept x N x (3 + 2n + n(n - 1)/2) x 8 + store``."""
    return values * frames_kept * nodes * (3 + 2 * n + n * (n - 1) // 2) * WORD + store


def training_bytes(batch: int, width: int, depth: int, n: int) -> int:
    """One training step of a SIREN: the activations of ``depth + 1`` layers of ``width`` float32 values per
    point with ``3 (n + 1)`` streams kept for the derivatives and their backward pass:
    ``batch x width x (depth + 1) x 4 x 3(n + 1)``."""
    return batch * width * (depth + 1) * 4 * 3 * (n + 1)


@dataclass(frozen=True)
class Need:
    """One part of a run's memory: what it is, its estimate in bytes and the setting that shrinks it."""

    what: str
    nbytes: int
    setting: str


def _size(nbytes: float) -> str:
    """Bytes as a human size (``3.2 GiB``)."""
    for unit, scale in (("TiB", 2**40), ("GiB", 2**30), ("MiB", 2**20), ("KiB", 2**10)):
        if nbytes >= scale:
            return f"{nbytes / scale:.3g} {unit}"
    return f"{int(nbytes)} B"


def check_memory(needs: Sequence[Need], limit: int | None, task: str) -> int:
    """The total of ``needs`` (bytes); a ValueError naming the estimate, ``limit`` (the memory available) and
    the setting of the largest part when the total exceeds ``limit`` (None: no bound)."""
    total = sum(need.nbytes for need in needs)
    if limit is None or total <= limit:
        return total
    largest = max(needs, key=lambda need: need.nbytes)
    parts = ", ".join(f"{need.what} {_size(need.nbytes)}" for need in needs if need.nbytes)
    raise ValueError(f"{task} needs about {_size(total)} of memory ({parts}), more than the {_size(limit)} available "
                     f"(runtime.memory_limit); shrink {largest.setting}")


def check_steps(steps: float, task: str, remedy: str, bound: int = MAX_STEPS, unit: str = "steps") -> int:
    """``steps`` as an int; a ValueError saying ``remedy`` (``raise ras.delta``) when it exceeds ``bound``."""
    if not steps <= bound:
        raise ValueError(f"{task} would take {steps:.3g} {unit}, more than the bound of {bound:.3g} "
                         f"(neural_ras.budgets); {remedy}")
    return int(steps)
