"""``neural-ras-ras ras.mode=sound``'s recipe: prove robust mode's grid values and write the proven set
(:func:`write_sound_run`).

The run writes what every run does (``ras.npz``, ``report.json``, ``controller.json``, ``ras.png``) and
``proof.npz``, the controller tables that :class:`~neural_ras.certification.proof.ProvenController` acts
from. ``ras.npz``'s reason is ``ACCEPTED`` for a proven candidate and ``NOT_PROVEN`` for the others (no draw:
the controller is the table); the report's ``certificate`` has ``kind: proof`` with what the proof assumes,
and ``proof`` the certificate's levels, held step and wall time. A proof that proves no candidate writes
its run and then raises :class:`NothingProvenError` with the reason (``neural-ras-ras`` exits 1).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch
from omegaconf import DictConfig

from neural_ras.certification.proof import PROOF_FILE, ProofRun, ProofSettings, prove_run
from neural_ras.configs import section, to_plain
from neural_ras.controller_spec import ControllerSpec
from neural_ras.grid.value_function import GridValueFunction
from neural_ras.io import json_ready, save_npz_atomic, write_json_atomic
from neural_ras.propagation import Reason
from neural_ras.run_folder import RunUnit


class NothingProvenError(RuntimeError):
    """A sound run proved no candidate (the message says why)."""


def proof_settings(cfg: DictConfig) -> ProofSettings:
    """The ``proof`` section of a ``neural-ras-ras`` config."""
    return section(ProofSettings, "proof", cfg.proof)


def _report(plan, run: ProofRun, level: float) -> dict[str, Any]:
    candidates = plan.candidates
    proven = int(run.proven.sum())
    count = int(run.proven.numel())
    reasons = {r.name: 0 for r in Reason}
    reasons["ACCEPTED"], reasons["NOT_PROVEN"] = proven, count - proven
    return {
        "problem": plan.problem.name, "mode": plan.mode.name, "candidates": count, "accepted": proven,
        "accepted_area": proven * candidates.cell_volume, "im_level": level, "reasons": reasons,
        "settings": json_ready(plan.settings.to_json()), "storage": plan.storage.to_json(),
        "candidate_grid": {"lo": list(candidates.lo), "hi": list(candidates.hi), "shape": list(candidates.shape)},
        "certificate": run.certificate(), "proof": run.summary(), "propagation_seconds": run.proof.seconds,
        "iterations": int(run.proof.members.numel()),
    }


def write_sound_run(cfg: DictConfig, plan, grid_values: dict[str, GridValueFunction], states: torch.Tensor,
                    unit: RunUnit, files: dict[str, str]) -> dict[str, Any]:
    """Prove the values on ``states`` (the run's candidates, ``(N, n)``) and write the run into ``unit``
    (``files``: the tool's extra files by name); returns the report."""
    run = prove_run(plan.problem, grid_values, states, proof_settings(cfg))
    level = run.proof.im.level if run.proof.im.level is not None else run.proof.im.l_star
    report = {**_report(plan, run, float(level)), "run_id": unit.run_id}
    accepted = run.proven.numpy()
    save_npz_atomic(
        unit.path("ras.npz"), states=states.numpy(), accepted=accepted,
        reason=np.where(accepted, int(Reason.ACCEPTED), int(Reason.NOT_PROVEN)),
        reason_names=np.array([r.name for r in Reason]), removal_time=np.zeros(len(accepted)),
        candidate_shape=np.array(plan.candidates.shape), draw=np.where(accepted, 0, -1),
        draw_key=np.zeros(len(accepted), dtype=np.int64), run_id=np.array(unit.run_id))
    write_json_atomic(unit.path("report.json"), report)
    run.save(unit.path(PROOF_FILE))
    grid = plan.problem.grid
    ControllerSpec(
        problem=to_plain(cfg.problem), grid={"lo": list(grid.lo), "hi": list(grid.hi), "shape": list(grid.shape)},
        mode=plan.mode.name, source="grid", grid_dir=str(Path(cfg.grid_dir).resolve()),
        settings=plan.settings.to_json(), im_level=float(level), checkpoint=str(cfg.checkpoint),
        storage=plan.storage.to_json(), run_id=unit.run_id,
    ).save(unit.staging)
    if cfg.plot:
        from neural_ras.plotting.figures import save_figure
        from neural_ras.plotting.proof import proof_figure

        figure = proof_figure(plan.problem, plan.candidates, states.numpy(), accepted)
        save_figure(figure, unit.path("ras.png"))
    for name, text in files.items():
        unit.path(name).write_text(text)
    return report


def check_proven(report: dict[str, Any]) -> None:
    """A :class:`NothingProvenError` when a sound run's ``report`` proves no candidate."""
    if report["accepted"] == 0:
        raise NothingProvenError(f"the proof certifies none of {report['candidates']} candidates of "
                                 f"{report['problem']}: {report['proof']['reason']}")
