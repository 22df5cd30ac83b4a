"""A proof's outcome on candidate states: which are proven, what the certificate says, and the file the
controller is rebuilt from (``proof.npz``).

A candidate ``x0`` is proven when it lies in ``C_0 = {chain_1(., t_0) <= L_0(c(x0))}`` on the proof's grid
(:mod:`.sweep`: ``L_0`` a level per cell); the certificate states what the proof rests on (:func:`certificate`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

from neural_ras.certification.proof.cells import CellGrid
from neural_ras.certification.proof.invariance import NOT_PROVEN
from neural_ras.certification.proof.settings import ProofSettings
from neural_ras.certification.proof.sweep import Proof, prove
from neural_ras.grid.value_function import GridValueFunction
from neural_ras.io import save_npz_atomic
from neural_ras.problem import Problem

PROOF_FILE = "proof.npz"
"""The controller tables of a sound run, beside its ``controller.json``."""


@dataclass(frozen=True)
class ProofRun:
    """A proof on candidate states.

    Attributes:
        problem: the problem proven.
        proof: the sweep's result.
        states: ``(N, n)`` candidates.
        proven: ``(N,)`` bool.
    """

    problem: Problem
    proof: Proof
    states: Tensor
    proven: Tensor

    @property
    def reason(self) -> str | None:
        """Why nothing is proven (None when something is)."""
        if bool(self.proven.any()):
            return None
        im = self.proof.im
        if im.level is None:
            if not im.settled:
                return (f"I_M's fixed point did not settle in {im.rounds} rounds (proof.im_rounds): its levels were "
                        "still falling, so no set inside {V_gamma <= l*} is proven invariant")
            return (f"no robustly invariant set inside {{V_gamma <= l* = {im.l_star:.6g}}}: I_M's fixed point "
                    f"emptied every cell in {im.rounds} rounds (see the figure's failing cells)")
        members, cells = self.proof.members, self.members_summary()
        if members.numel() and int(members[0]) > 0:
            return (f"the certificate at s = 0 meets {int(members[0])} cells of the proof's grid, but no candidate "
                    f"lies in it (cells meeting it per step start, from the end: {cells})")
        empty = (members == 0).nonzero().squeeze(-1)
        since = float(empty.max()) * self.proof.delta if empty.numel() else 0.0
        return (f"the certificate is empty at s = 0: from the step start s = {since:.6g} s back, no cell's states "
                f"can be kept in it to the end (cells meeting it per step start, from the end: {cells})")

    def members_summary(self) -> str:
        """How many cells meet the certificate at a few step starts, from the end back to ``s = 0``."""
        members = self.proof.members
        last = members.numel() - 1
        picks = sorted({round(i * last / 4) for i in range(5)}, reverse=True) if members.numel() else []
        return ", ".join(f"s = {k * self.proof.delta:.6g}: {int(members[k])}" for k in picks)

    def certificate(self) -> dict[str, Any]:
        """What the report says of the set: the kind of the guarantee and what it assumes."""
        proof = self.proof
        return {
            "kind": "proof",
            "proven": int(self.proven.sum()),
            "claim": ("from every proven state, the controller rebuilt from controller.json and proof.npz (a held "
                      "control per cell and step, I_M's table from the first step start in I_M at or after the last "
                      "deadline) meets every target at its deadline, avoids the forever obstacle for all time and "
                      "every windowed obstacle in its window, and enters I_M within finish_horizon and stays in it, "
                      "for every measurable disturbance signal in the box"),
            "stabilize": None if proof.im.level is None else (
                f"I_M = {{V_gamma <= L(cell)}}, a level per cell of at most {proof.im.level:.6g} (inside the "
                f"largest sublevel set clear of the forever obstacle, V_gamma <= l* = {proof.im.l_star:.6g}), is "
                "robustly invariant under I_M's table: every state in it stays in it"),
            "assumes": [
                "the dynamics and the disturbance box as given (rigorous interval enclosures of the system's drift, "
                "constant input matrices)",
                f"the control held for delta = {proof.delta:.6g} s from each step start (sample and hold), in I_M for "
                f"{proof.im.delta:.6g} s",
                "obstacle functions are 1-Lipschitz signed distances and target functions convex (balls, boxes)",
                f"a float margin of {proof.margin:.3g} on every comparison, which dominates the float64 rounding of "
                "the bounds",
            ],
            "not_assumed": "nothing about the values' accuracy: a wrong value proves less, never a wrong state",
        }

    def summary(self) -> dict[str, Any]:
        """The report's ``proof`` section."""
        proof = self.proof
        return {
            "delta": proof.delta, "im_delta": proof.im.delta, "seconds": proof.seconds,
            "steps": int(proof.members.numel()),
            "cells_at_start": int(proof.members[0]) if proof.members.numel() else 0,
            "cells_at_deadlines": proof.deadline_members.tolist(), "cells_at_end": proof.end_members,
            "im_level": proof.im.level, "l_star": proof.im.l_star, "im_cells": int(proof.im.meets().sum()),
            "im_rounds": proof.im.rounds,
            "margin": proof.margin, "cells_per_step": self.members_summary(), "settings": proof.settings.to_json(),
            "reason": self.reason,
        }

    def save(self, path: str | Path) -> None:
        """``proof.npz`` (atomically): what :class:`~neural_ras.certification.proof.controller.ProvenController`
        acts from."""
        proof = self.proof
        save_npz_atomic(
            path, delta=np.array(proof.delta), im_delta=np.array(proof.im.delta), controls=proof.controls.numpy(),
            start_levels=proof.start_levels.numpy(), members=proof.members.numpy(),
            step_values=np.array(proof.step_values), step_times=proof.step_times.numpy(), tables=proof.tables.numpy(),
            im_table=proof.im.table.numpy(), im_levels=proof.im.levels.numpy(),
            refine=np.array(proof.settings.refine), im_refine=np.array(proof.settings.im_refine),
            margin=np.array(proof.margin),
        )


def proven_states(problem: Problem, proof: Proof, states: Tensor) -> Tensor:
    """``(N,)`` bool: the states of ``states`` ``(N, n)`` in ``C_0`` (module docstring): in a cell that meets it
    (the table controls it at step 0; a cell below its least corner holds no state of ``C_0``, whatever the
    rounding of the interpolant there) and at most the cell's level."""
    if proof.im.level is None or not proof.members.numel():
        return torch.zeros(states.shape[0], dtype=torch.bool)
    fine = problem.grid.refined(proof.settings.refine)
    x = states.to(torch.float64)
    cell = CellGrid(fine).cell_of(x)
    level = proof.start_levels.reshape(-1)[cell.clamp(min=0)]
    meets = proof.tables[0].reshape(-1)[cell.clamp(min=0)] != NOT_PROVEN
    return (cell >= 0) & meets & (fine.interpolate(proof.start_nodes, x) <= level)  # NaN off the grid: False


def prove_run(problem: Problem, values: Mapping[str, GridValueFunction], states: Tensor, settings: ProofSettings
              ) -> ProofRun:
    """Prove robust mode's ``values`` (:func:`~neural_ras.certification.proof.sweep.prove`) and keep the
    candidates ``states`` ``(N, n)`` it proves."""
    proof = prove(problem, values, settings)
    return ProofRun(problem, proof, states, proven_states(problem, proof, states))
