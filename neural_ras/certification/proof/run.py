"""A proof's outcome on candidate states: which are proven, what the certificate says, and the file the
controller is rebuilt from (``proof.npz``).

A candidate ``x0`` is proven when it lies in ``C_0 = {chain_1(., t_0) <= L_0}`` on the proof's grid
(:mod:`.sweep`); the certificate states what the proof rests on (:func:`certificate`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

from neural_ras.certification.proof.cells import refined_nodes
from neural_ras.certification.proof.settings import ProofSettings
from neural_ras.certification.proof.sweep import BINDING_NAMES, Proof, prove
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
        if self.proof.im.level is None:
            return ("I_M is not proven invariant at any level up to l* = "
                    f"{self.proof.im.l_star:.6g}: some cell meeting it can leave it (see the figure's failing cells)")
        return (f"the certificate's level at s = 0 is {float(self.proof.levels[0]):.6g}, which no candidate's chain_1 "
                "value is below: the levels sank, step after step, to where the binding cells held them "
                f"({self.binding_summary()})")

    def binding_summary(self) -> str:
        """How often each cause bound a step's level."""
        counts = torch.bincount(self.proof.binding_reason.clamp(min=0), minlength=len(BINDING_NAMES))
        return ", ".join(f"{name}: {int(c)} steps" for name, c in zip(BINDING_NAMES, counts.tolist()))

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
                f"inside I_M = {{V_gamma <= {proof.im.level:.6g}}} each held step lowers V_gamma by at least delta "
                f"hat_gamma times its cell's least value until V_gamma <= {proof.im.stabilize_level:.6g}, which then "
                "holds"),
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
            "steps": int(proof.levels.numel()),
            "start_level": float(proof.levels[0]) if proof.levels.numel() else None,
            "deadline_levels": proof.deadline_levels.tolist(), "end_level": proof.end_level,
            "im_level": proof.im.level, "l_star": proof.im.l_star, "stabilize_level": proof.im.stabilize_level,
            "margin": proof.margin, "binding": self.binding_summary(), "settings": proof.settings.to_json(),
            "reason": self.reason,
        }

    def save(self, path: str | Path) -> None:
        """``proof.npz`` (atomically): what :class:`~neural_ras.certification.proof.controller.ProvenController`
        acts from."""
        proof = self.proof
        save_npz_atomic(
            path, delta=np.array(proof.delta), im_delta=np.array(proof.im.delta), controls=proof.controls.numpy(),
            levels=proof.levels.numpy(),
            step_values=np.array(proof.step_values), step_times=proof.step_times.numpy(), tables=proof.tables.numpy(),
            im_table=proof.im.table.numpy(), im_level=np.array(np.nan if proof.im.level is None else proof.im.level),
            refine=np.array(proof.settings.refine), im_refine=np.array(proof.settings.im_refine),
            margin=np.array(proof.margin), binding=proof.binding.numpy(), binding_reason=proof.binding_reason.numpy(),
        )


def proven_states(problem: Problem, values: Mapping[str, GridValueFunction], proof: Proof, states: Tensor) -> Tensor:
    """``(N,)`` bool: the states of ``states`` ``(N, n)`` in ``C_0`` (module docstring)."""
    if proof.im.level is None or not proof.levels.numel():
        return torch.zeros(states.shape[0], dtype=torch.bool)
    fine = problem.grid.refined(proof.settings.refine)
    nodes = refined_nodes(problem.grid, values[proof.step_values[0]].frame(float(proof.step_times[0])),
                          proof.settings.refine)
    return fine.interpolate(nodes, states.to(torch.float64)) <= proof.levels[0]  # NaN off the grid: False


def prove_run(problem: Problem, values: Mapping[str, GridValueFunction], states: Tensor, settings: ProofSettings
              ) -> ProofRun:
    """Prove robust mode's ``values`` (:func:`~neural_ras.certification.proof.sweep.prove`) and keep the
    candidates ``states`` ``(N, n)`` it proves."""
    proof = prove(problem, values, settings)
    return ProofRun(problem, proof, states, proven_states(problem, values, proof, states))
