"""The rows Algorithm 1 propagates: every candidate once per control draw, then the tracked states
(:func:`initial_batch`), the rows still in (:class:`Candidates`) and the tracked trajectories
(:class:`Tracks`); :func:`per_candidate` folds the rows' outcomes back onto the candidates."""

from __future__ import annotations

import copy
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import torch
from torch import Tensor

from neural_ras.problem import Problem
from neural_ras.propagation.policies import check_policy
from neural_ras.propagation.result import Reason, Trajectory
from neural_ras.propagation.stepper import RASStepper
from neural_ras.propagation.streams import draw_keys, state_keys


@dataclass
class Batch:
    """The rows of a run: ``x`` ``(K N + T, n)`` (draw ``k`` of candidate ``c`` is row ``k N + c``; the
    ``T`` tracked states follow), their control and disturbance ``keys`` ``(K N + T,)``, each row's
    disturbance policy ``policies[policy_index[r]]`` (``policies[0]`` is the settings', the tracked
    states'), the candidates ``states`` ``(N, n)`` and the tracked ``names``."""

    states: Tensor
    x: Tensor
    keys: Tensor
    disturbance_keys: Tensor
    policies: tuple[str, ...]
    policy_index: Tensor
    names: list[str]


def _as_keys(keys: Tensor | None, default: Tensor, label: str) -> Tensor:
    if keys is None:
        return default
    keys = torch.as_tensor(keys, device=default.device)
    if keys.dtype != torch.int64 or keys.shape != default.shape:
        raise ValueError(f"{label} must be int64 of shape {tuple(default.shape)}, got {keys.dtype} {tuple(keys.shape)}")
    return keys


def initial_batch(
    problem: Problem,
    stepper: RASStepper,
    states: Tensor,
    track: Mapping[str, Sequence[float] | Tensor] | None,
    keys: Tensor | None = None,
    disturbance_keys: Tensor | None = None,
    disturbances: Sequence[str] | None = None,
) -> Batch:
    """The rows of a run of ``states`` ``(N, n)`` with ``stepper.settings.draws`` draws each: the candidates
    checked (inside the grid), their keys (default :func:`state_keys`, mixed per draw by :func:`draw_keys`;
    the disturbance keys default to the control keys), their disturbance policies (``disturbances``, one
    per candidate; default the settings'), the tracked states appended with their own keys."""
    n = problem.dynamics.state_dim
    states = torch.as_tensor(states, dtype=stepper.dtype, device=stepper.device)
    if states.ndim != 2 or states.shape[-1] != n or states.shape[0] == 0:
        raise ValueError(f"candidate states must be a non-empty (N, {n}) array, got {tuple(states.shape)}")
    names = list(track or {})
    extra = [torch.as_tensor(track[k], dtype=stepper.dtype, device=stepper.device).reshape(n) for k in names]
    tracked = torch.stack(extra) if extra else states.new_zeros(0, n)
    outside = ~problem.grid.contains(torch.cat([states, tracked]))
    if outside.any():
        bad = torch.cat([states, tracked])[outside][0].tolist()
        raise ValueError(
            f"{int(outside.sum())} initial states lie outside the grid, e.g. {bad}; grid is "
            f"[{list(problem.grid.lo)}, {list(problem.grid.hi)}]"
        )
    base = _as_keys(keys, state_keys(states), "keys")
    dbase = _as_keys(disturbance_keys, base, "disturbance_keys")
    draws = stepper.settings.draws
    control = [draw_keys(base, k) for k in range(draws)]
    disturbance = [dbase if disturbance_keys is not None else c for c in control]
    x = torch.cat([states.repeat(draws, 1), tracked])
    policies, index = _policy_rows(stepper.settings.disturbance, disturbances, states.shape[0])
    policy_index = torch.cat([index.repeat(draws), index.new_zeros(tracked.shape[0])]).to(stepper.device)
    return Batch(states, x, torch.cat([*control, state_keys(tracked)]),
                 torch.cat([*disturbance, state_keys(tracked)]), policies, policy_index, names)


def _policy_rows(default: str, disturbances: Sequence[str] | None, count: int) -> tuple[tuple[str, ...], Tensor]:
    """``(policies, index)``: the distinct policies, ``default`` first, and each candidate's index into
    them ``(count,)``."""
    if disturbances is None:
        return (default,), torch.zeros(count, dtype=torch.int64)
    if isinstance(disturbances, str) or len(disturbances) != count:
        raise ValueError(f"disturbances must name one policy per candidate ({count}), got {disturbances!r:.80}")
    policies = [default, *sorted({check_policy(str(p)) for p in disturbances} - {default})]
    position = {p: i for i, p in enumerate(policies)}
    return tuple(policies), torch.tensor([position[str(p)] for p in disturbances], dtype=torch.int64)


ROW_FIELDS = ("x", "index", "keys", "disturbance_keys", "policy_index")
""":class:`Candidates`' per-row tensors (the reasons and removal times are every row's, kept whole)."""


class Candidates:
    """The rows still propagating: their current points ``x``, rows in the batch (``index``), control
    and disturbance random-stream keys, disturbance policies (``policy_index`` into ``policies``), and
    every row's reason code and removal time so far (-1 / NaN: still in).

    Args:
        x: ``(R, n)`` the rows' initial states (the batch's ``x``, or those wrapped into the grid).
        batch: the run's rows (keys and policies).
        stepper: where the tensors live.
    """

    def __init__(self, x: Tensor, batch: Batch, stepper: RASStepper) -> None:
        total = x.shape[0]
        self.reasons = torch.full((total,), -1, dtype=torch.int64, device=stepper.device)
        self.end_times = torch.full((total,), math.nan, dtype=stepper.dtype, device=stepper.device)
        self.index = torch.arange(total, device=stepper.device)
        self.keys = batch.keys
        self.disturbance_keys = batch.disturbance_keys
        self.policies = batch.policies
        self.policy_index = batch.policy_index
        self.x = x

    @property
    def empty(self) -> bool:
        """No row is left."""
        return self.index.numel() == 0

    def blocks(self, rows: int) -> list[Candidates]:
        """The rows in blocks of at most ``rows``, each stepping on its own; every block writes its reasons
        and removal times into this object's."""
        if self.index.numel() <= rows:
            return [self]
        out = []
        for start in range(0, self.index.numel(), rows):
            block = copy.copy(self)
            block.keep(slice(start, start + rows))
            out.append(block)
        return out

    def keep(self, keep: Tensor | slice) -> None:
        """Keep the rows ``keep`` (a mask or a slice) only."""
        for name in ROW_FIELDS:
            setattr(self, name, getattr(self, name)[keep])

    def remove(self, mask: Tensor, reason: Reason, when: float) -> None:
        """Remove the states ``mask`` flags with ``reason`` at forward time ``when``."""
        if mask.any():
            self.reasons[self.index[mask]] = int(reason)
            self.end_times[self.index[mask]] = when
            self.keep(~mask)

    def remove_coded(self, code: Tensor, start: float, end: float) -> None:
        """Remove every state with a code ``>= 0``: at the step's ``end`` when it left the grid or missed
        its target there, at its ``start`` otherwise (an empty ACS, an obstacle hit during the step)."""
        removed = code >= 0
        if removed.any():
            late = (code == int(Reason.LEFT_GRID)) | (code == int(Reason.MISSED_TARGET))
            self.reasons[self.index[removed]] = code[removed]
            times = self.end_times.new_full(late.shape, start)
            times[late] = end
            self.end_times[self.index[removed]] = times[removed]
            self.keep(~removed)


class Tracks:
    """The recorded trajectories of the tracked states (rows ``first, first + 1, ...`` of the batch):
    step-start states, held controls and the realised disturbance of every sub-step."""

    def __init__(self, names: Sequence[str], x: Tensor, first: int) -> None:
        self.names = list(names)
        self.first = first
        self.paths: dict[int, list[Tensor]] = {first + i: [x[first + i]] for i in range(len(self.names))}
        self.controls: dict[int, list[Tensor]] = {first + i: [] for i in range(len(self.names))}
        self.disturbances: dict[int, list[Tensor]] = {first + i: [] for i in range(len(self.names))}

    def record(self, index: Tensor, controls: Tensor, disturbances: Tensor, end_points: Tensor, empty: Tensor) -> None:
        """Append the held control ``controls (N, m)``, the sub-steps' disturbances ``disturbances
        (substeps, N, k)`` and the end point ``end_points (N, n)`` of every tracked state that took the step."""
        for pos in ((index >= self.first) & ~empty).nonzero().flatten().tolist():
            row = int(index[pos])
            self.controls[row].append(controls[pos])
            self.disturbances[row].append(disturbances[:, pos])
            self.paths[row].append(end_points[pos])

    def trajectories(self, stepper: RASStepper, candidates: Candidates) -> dict[str, Trajectory]:
        """The tracked states' trajectories by name."""
        dynamics, substeps = stepper.dynamics, stepper.settings.substeps
        out = {}
        for i, name in enumerate(self.names):
            row = self.first + i
            path = torch.stack(self.paths[row])
            out[name] = Trajectory(
                times=torch.arange(path.shape[0], dtype=stepper.dtype) * stepper.delta,
                states=path,
                controls=_stacked(self.controls[row], path.new_zeros(0, dynamics.control_dim)),
                disturbances=_stacked(self.disturbances[row], path.new_zeros(0, substeps, dynamics.disturbance_dim)),
                reason=Reason(int(candidates.reasons[row])),
                end_time=float(candidates.end_times[row]),
            )
        return out


def _stacked(rows: list[Tensor], empty: Tensor) -> Tensor:
    """``rows`` stacked along a new first dim; ``empty`` when there are none."""
    return torch.stack(rows) if rows else empty


def per_candidate(candidates: Candidates, n_cand: int, draws: int) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """``(reasons (N,), removal_times (N,), draw (N,), draw_accepted (N, K))`` from the rows' outcomes:
    a candidate is accepted when any draw is, with the reason and time of its first accepted draw;
    otherwise it keeps draw 0's. ``draw`` is that first accepted draw, -1 for a rejected candidate."""
    reasons = candidates.reasons[: n_cand * draws].reshape(draws, n_cand)
    times = candidates.end_times[: n_cand * draws].reshape(draws, n_cand)
    accepted = (reasons == int(Reason.ACCEPTED)).T
    first = torch.where(accepted.any(-1), accepted.to(torch.int64).argmax(-1), torch.zeros_like(reasons[0]))
    pick = first.unsqueeze(0)
    draw = torch.where(accepted.any(-1), first, torch.full_like(first, -1))
    return reasons.gather(0, pick)[0], times.gather(0, pick)[0], draw, accepted
