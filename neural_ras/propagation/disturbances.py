"""The disturbance a run realises: Algorithm 1's worst case, random signals, and the adversaries of
robust mode's falsification gate.

A policy gives, for each held step, a schedule ``d(i, x)``: the disturbance ``(N, k)`` held over RK4
sub-step ``i`` of the step, which starts at the states ``x``. Policies:

* ``worst_case``: the ``d*`` of the active value (the first in-band half-space; Algorithm 1's choice);
* ``zero``; ``uniform`` / ``bang_bang``: a random point / corner of the box per step;
* ``uniform_substep`` / ``bang_bang_substep``: the same, redrawn at every RK4 sub-step;
* ``corner_<c>``: box corner ``c`` (bit ``l`` of ``c`` picks the upper bound of input ``l``), always;
* ``worst_of_<name>``: value ``<name>``'s own worst case while its window holds the step, else
  ``worst_case``;
* ``gradient``: at every sub-step, the corner that increases (to first order) the sum of the unit
  gradients of the step's primary value, of the next phase's value at the start of its window and of
  the active obstacle functions: it pushes the state out of its tube, away from the next hand-over and
  towards the obstacles at once.

A run can give each row its own policy (:func:`mixed_schedule`): the falsification gate runs its whole
adversary suite as one batch that way.

Random draws are counter-based (:func:`~neural_ras.propagation.streams.hash_uniform`) on the rows'
disturbance keys, so a run is reproducible and independent of the batch.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence

import torch
from torch import Tensor

from neural_ras.acs import HalfSpace
from neural_ras.propagation.stepper import RASStepper
from neural_ras.propagation.streams import hash_uniform

Schedule = Callable[[int, Tensor], Tensor]
"""``d(substep, x)``: the disturbance ``(N, k)`` over one RK4 sub-step starting at ``x`` ``(N, n)``."""


def _active_worst(halfspaces: Sequence[HalfSpace]) -> Tensor:
    """The worst case of the first active half-space (of the primary one where none is active)."""
    chosen = halfspaces[0].worst_disturbance
    taken = halfspaces[0].active.clone()
    for hs in halfspaces[1:]:
        use = hs.active & ~taken
        chosen = torch.where(use.unsqueeze(-1), hs.worst_disturbance, chosen)
        taken |= use
    return chosen


def _corner(stepper: RASStepper, index: int, rows: int) -> Tensor:
    k = stepper.dynamics.disturbance_dim
    if not 0 <= index < 2**k:
        raise ValueError(f"disturbance corner_{index} does not exist: the box has {2**k} corners (0..{2**k - 1})")
    bits = torch.tensor([(index >> bit) & 1 for bit in range(k)], dtype=stepper.dtype, device=stepper.device)
    return (stepper.d_lo + bits * (stepper.d_hi - stepper.d_lo)).expand(rows, k)


def _random(stepper: RASStepper, keys: Tensor, step: int, stream: int, corners: bool) -> Tensor:
    settings = stepper.settings
    seed = settings.seed if settings.disturbance_seed is None else settings.disturbance_seed
    k = stepper.dynamics.disturbance_dim
    draws = torch.stack([hash_uniform(seed, keys, step, stream + c, stepper.dtype) for c in range(k)], -1)
    if corners:
        draws = (draws > 0.5).to(stepper.dtype)
    return stepper.d_lo + draws * (stepper.d_hi - stepper.d_lo)


def _worst_of(stepper: RASStepper, name: str, x: Tensor, step: int, fallback: Tensor) -> Tensor:
    """Value ``name``'s worst case at ``x`` while its window holds the step, ``fallback`` elsewhere."""
    if name not in stepper.values:
        raise ValueError(f"disturbance worst_of_{name}: the run has no value {name!r}; it has {sorted(stepper.values)}")
    s = step * stepper.delta
    window = stepper.problem.value_window(name)
    if window is not None and not window[0] - 1e-9 <= s < window[1] - 1e-9:
        return fallback
    grad = stepper.values[name].gradients(x, stepper.problem.value_time(name, s))[0].to(x)
    return _corner_along(stepper, x, grad)


def _corner_along(stepper: RASStepper, x: Tensor, direction: Tensor) -> Tensor:
    """The box corner maximising ``direction . G_d d`` at ``x`` (the centre where the coefficient is 0)."""
    return stepper.dynamics.optimal_disturbance(x, torch.nan_to_num(direction))


def _unit(grad: Tensor) -> Tensor:
    return torch.nan_to_num(grad / grad.norm(dim=-1, keepdim=True).clamp_min(1e-12))


def _gradient_adversary(stepper: RASStepper, step: int) -> Schedule:
    """The ``gradient`` policy's schedule (see the module docstring)."""
    s = step * stepper.delta
    primary, following = stepper.phase_values(step)
    obstacles = stepper.active_obstacles(step)

    def schedule(_: int, x: Tensor) -> Tensor:
        push = _unit(stepper.values[primary].gradients(x, stepper.problem.value_time(primary, s))[0].to(x))
        if following is not None:
            window = stepper.problem.value_window(following)
            push = push + _unit(stepper.values[following].gradients(x, window[0] - window[1])[0].to(x))
        for obstacle in obstacles:
            with torch.enable_grad():
                z = x.detach().requires_grad_(True)
                (grad,) = torch.autograd.grad(obstacle.obstacle_function(z).sum(), z)
            push = push + _unit(grad)
        return _corner_along(stepper, x, push)

    return schedule


def schedule_for(
    stepper: RASStepper, policy: str, halfspaces: Sequence[HalfSpace], keys: Tensor, step: int, x: Tensor
) -> Schedule:
    """The disturbance schedule of ``policy`` for step ``step`` of the rows with disturbance ``keys``
    ``(N,)``, starting at ``x`` ``(N, n)``, given the step's half-spaces (primary first)."""
    return _schedule(stepper, policy, lambda: _active_worst(halfspaces), keys, step, x)


def _schedule(
    stepper: RASStepper, policy: str, worst: Callable[[], Tensor], keys: Tensor, step: int, x: Tensor
) -> Schedule:
    """:func:`schedule_for` with the rows' active worst case ``worst()`` ``(N, k)`` asked only by the policies
    that use it."""
    k = stepper.dynamics.disturbance_dim
    rows = keys.shape[0]
    if k == 0 or policy == "zero":
        zero = torch.zeros(rows, k, dtype=stepper.dtype, device=stepper.device)
        return lambda _i, _x: zero
    if policy in ("uniform_substep", "bang_bang_substep"):
        corners = policy == "bang_bang_substep"
        return lambda i, _x: _random(stepper, keys, step * stepper.settings.substeps + i, 2000, corners)
    if policy == "gradient":
        return _gradient_adversary(stepper, step)
    if policy.startswith("corner_"):
        fixed = _corner(stepper, int(policy[len("corner_"):]), rows)
        return lambda _i, _x: fixed
    if policy in ("uniform", "bang_bang"):
        drawn = _random(stepper, keys, step, 1000, policy == "bang_bang")
        return lambda _i, _x: drawn
    chosen = worst()
    if policy.startswith("worst_of_"):
        chosen = _worst_of(stepper, policy[len("worst_of_"):], x, step, chosen)
    return lambda _i, _x: chosen


def _row_groups(index: Tensor, used: Sequence[int]) -> list[slice] | list[Tensor]:
    """The rows of each policy of ``used``: slices where ``index`` is sorted (the gate's batch, one block per
    adversary: views, no copies), else index tensors."""
    if bool((index[1:] >= index[:-1]).all()):
        bounds = torch.searchsorted(index, torch.tensor([*used, used[-1] + 1], device=index.device)).tolist()
        return [slice(bounds[j], bounds[j + 1]) for j in range(len(used))]
    return [(index == p).nonzero().flatten() for p in used]


def mixed_schedule(
    stepper: RASStepper,
    policies: Sequence[str],
    index: Tensor,
    halfspaces: Sequence[HalfSpace],
    keys: Tensor,
    step: int,
    x: Tensor,
) -> Schedule:
    """The schedule of rows that each follow their own policy, ``policies[index[r]]`` for row ``r``
    (``index`` ``(N,)`` int64): each policy's schedule on its own rows, so a row's disturbance is the one a run
    of that policy alone would give it (every operation is per row). The active worst case is computed once
    for all rows, and only when a policy asks for it."""
    used = [0] if len(policies) == 1 else torch.unique(index).tolist()
    if len(used) == 1:
        return schedule_for(stepper, policies[used[0]], halfspaces, keys, step, x)
    groups = _row_groups(index, used)
    everyone = functools.cache(lambda: _active_worst(halfspaces))
    parts = [(rows, _schedule(stepper, policies[p], lambda rows=rows: everyone()[rows], keys[rows], step, x[rows]))
             for p, rows in zip(used, groups)]
    contiguous = isinstance(groups[0], slice)

    def schedule(i: int, y: Tensor) -> Tensor:
        if contiguous:
            return torch.cat([part(i, y[rows]) for rows, part in parts])
        out = y.new_empty(y.shape[0], stepper.dynamics.disturbance_dim)
        for rows, part in parts:
            out[rows] = part(i, y[rows])
        return out

    return schedule
