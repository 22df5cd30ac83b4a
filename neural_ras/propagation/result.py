"""The outcome of Algorithm 1: why each candidate left (:class:`Reason`), tracked trajectories and
the run's result (:class:`RASResult`)."""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum
from typing import Any

import torch
from torch import Tensor

from neural_ras.io import json_ready
from neural_ras.propagation.modes import Mode
from neural_ras.propagation.settings import PropagationSettings


class Reason(IntEnum):
    """Why a candidate left the candidate set (ACCEPTED: it entered ``I_M`` after every task)."""

    ACCEPTED = 0
    EMPTY_ACS = 1
    LEFT_GRID = 2
    MISSED_TARGET = 3
    HIT_OBSTACLE = 4
    BUDGET_EXHAUSTED = 5
    GRID_REACH = 6  # removed by a grid cross-check (``checks`` of :func:`propagate`, :mod:`neural_ras.certification`)
    GRID_AVOID = 7
    GRID_STABILIZE = 8
    FALSIFIED = 9  # robust mode: accepted, then failed a re-run under an adversary (neural_ras.certification.gate)
    NOT_PROVEN = 10  # sound mode: outside the proven set (neural_ras.certification.proof)


@dataclass
class Trajectory:
    """One tracked state's sample-and-hold trajectory: over ``[times[i], times[i + 1]]`` the control
    ``controls[i]`` is held from ``states[i]`` to ``states[i + 1]``, with the disturbance ``disturbances[i, j]``
    over its RK4 sub-step ``j``.

    Attributes:
        times: ``(K + 1,)`` forward times of the step starts (and the final point).
        states: ``(K + 1, n)`` (periodic dims wrapped into the grid).
        controls: ``(K, m)`` the held controls.
        disturbances: ``(K, substeps, k)`` the realised disturbances (``k = 0`` without a disturbance input).
        reason: how it ended.
        end_time: forward time of acceptance or removal.
    """

    times: Tensor
    states: Tensor
    controls: Tensor
    disturbances: Tensor
    reason: Reason
    end_time: float

    def to_json(self) -> dict[str, Any]:
        """The trajectory's outcome as a JSON-ready dict (not its states)."""
        return json_ready({
            "initial_state": self.states[0].tolist(),
            "outcome": "success" if self.reason == Reason.ACCEPTED else "failure",
            "reason": self.reason.name,
            "end_time": self.end_time,
            "final_state": self.states[-1].tolist(),
            "steps": int(self.controls.shape[0]),
        })


@dataclass
class RASResult:
    """The outcome of Algorithm 1.

    Attributes:
        states: ``(N, n)`` candidate initial states.
        accepted: ``(N,)`` bool, the under-approximated RAS set.
        reasons: ``(N,)`` int64 :class:`Reason` codes.
        removal_times: ``(N,)`` forward time of removal (of acceptance for accepted states).
        iterations: number of sample-and-hold steps run (the paper's "total iteration").
        wall_time: seconds spent in the loop (I_M level excluded).
        settings: what was used.
        mode: the mode it ran in (``settings.mode`` resolved for the problem).
        im_level: ``l*`` of ``I_M = {V_gamma < l*}``.
        delta: the step used.
        trajectories: tracked states by name.
        draw: ``(N,)`` int64, the first accepted control draw of each candidate (-1: none).
        draw_accepted: ``(N, K)`` bool, which of the ``K = settings.draws`` draws were accepted.
        draw_keys: ``(N, K)`` int64, each draw's control random-stream key (``propagate(keys=...)``
            with column ``k`` repeats draw ``k``).
    """

    states: Tensor
    accepted: Tensor
    reasons: Tensor
    removal_times: Tensor
    iterations: int
    wall_time: float
    settings: PropagationSettings
    mode: Mode
    im_level: float
    delta: float
    trajectories: dict[str, Trajectory] = field(default_factory=dict)
    draw: Tensor | None = None
    draw_accepted: Tensor | None = None
    draw_keys: Tensor | None = None

    def certified_keys(self) -> Tensor:
        """``(N,)`` int64: each candidate's certified control draw's random-stream key (draw 0's for a
        rejected one)."""
        draw = self.draw.clamp_min(0)
        return self.draw_keys.gather(1, draw.unsqueeze(-1))[:, 0]

    def reason_counts(self) -> dict[str, int]:
        """Number of candidates per reason name."""
        counts = torch.bincount(self.reasons, minlength=len(Reason))
        return {r.name: int(counts[r]) for r in Reason}

    def to_json(self) -> dict[str, Any]:
        """Mode, counts, iterations, time, reasons, ``I_M`` level, settings and tracked outcomes as a JSON-ready
        dict."""
        return json_ready({
            "mode": self.mode.name,
            "candidates": int(self.accepted.numel()),
            "accepted": int(self.accepted.sum()),
            "iterations": self.iterations,
            "propagation_seconds": self.wall_time,
            "reasons": self.reason_counts(),
            "im_level": self.im_level,
            "delta": self.delta,
            "settings": self.settings.to_json(),
            "accepted_per_draw": None if self.draw_accepted is None else self.draw_accepted.sum(0).tolist(),
            "trajectories": {name: tr.to_json() for name, tr in self.trajectories.items()},
        })
