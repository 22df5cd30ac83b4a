"""Each tool's run estimated before it allocates or starts (:mod:`neural_ras.budgets` has the formulas and
bounds): the values a grid solve holds, the values, candidates, propagation batch, held-step frames and
gate batch of a RAS run, the steps of Algorithm 1, a training's batch and points. A run over a bound is
refused with a ValueError naming the estimate, the memory available (``runtime.memory_limit``) and the
setting that shrinks it."""

from __future__ import annotations

import math
from collections.abc import Sequence

from neural_ras.acs.held_step import FRAME_CACHE
from neural_ras.budgets import (
    MAX_TRAINING_POINTS,
    Need,
    check_memory,
    check_steps,
    held_step_bytes,
    row_bytes,
    solve_bytes,
    training_bytes,
    value_bytes,
    value_frames,
)
from neural_ras.certification.gate import SCENARIO_OVERDRAW, GateSettings
from neural_ras.certification.proof.bounds import CHUNK_ELEMENTS, candidate_controls
from neural_ras.certification.proof.cells import CellGrid
from neural_ras.certification.proof.held_values import programme_bytes
from neural_ras.certification.proof.settings import ProofSettings
from neural_ras.certification.proof.sweep import proof_step
from neural_ras.domain import Grid
from neural_ras.grid.storage import DEFAULT_STORAGE, ValueStorage
from neural_ras.problem import Problem
from neural_ras.propagation import PropagationSettings
from neural_ras.propagation.modes import Mode


def value_needs(problem: Problem, names: Sequence[str], setting: str,
                storage: ValueStorage = DEFAULT_STORAGE) -> list[Need]:
    """The values ``names`` held at once as ``storage`` keeps them (:func:`~neural_ras.budgets.value_bytes`
    each) and the peak of solving or reading the largest (:func:`~neural_ras.budgets.solve_bytes`); ``setting``
    shrinks them."""
    nodes, n = problem.grid.num_nodes, problem.dynamics.state_dim
    frames = [value_frames(problem, name) for name in names]
    stored = storage.gradients == "stored"
    held = sum(value_bytes(f, nodes, n, storage.torch_dtype.itemsize, stored, 0 if stored else storage.frame_cache)
               for f in frames)
    peak = solve_bytes(max(frames, default=1), nodes, n, stored)
    return [Need("values", held, setting if stored else f"{setting} or storage.dtype=float32"),
            Need("solving one", peak, setting)]


def check_grid_budget(problem: Problem, names: Sequence[str], limit: int | None) -> None:
    """``neural-ras-grid``'s values ``names`` against ``limit`` bytes (before the first solve; the solved values
    are held as a default :class:`~neural_ras.grid.storage.ValueStorage` keeps them)."""
    check_memory(value_needs(problem, names, "grid.shape"), limit, f"solving {problem.name}'s {list(names)}")


def propagation_steps(problem: Problem, mode: Mode, settings: PropagationSettings) -> float:
    """Algorithm 1's steps: ``(t_{r,q1} + stabilize budget) / delta`` (the mode's step and budget)."""
    delta = mode.delta(settings.delta)
    return math.ceil((problem.reach_times[-1] + mode.stabilize_budget(settings.stabilize_budget)) / delta - 1e-9)


def _rows(problem: Problem, names: Sequence[str], settings: PropagationSettings, rows: int) -> int:
    """``rows`` of Algorithm 1's batch: what each row keeps for the whole run (``n + 6`` words: its point, index,
    keys, policy, reason and removal time) and the step's temporaries of at most ``settings.batch_rows`` rows at
    once (:func:`~neural_ras.budgets.row_bytes`)."""
    dyn = problem.dynamics
    per_row = row_bytes(dyn.state_dim, dyn.control_dim, dyn.disturbance_dim, len(names), settings.substeps)
    return rows * (dyn.state_dim + 6) * 8 + min(rows, settings.batch_rows) * per_row


def check_ras_budget(
    problem: Problem,
    names: Sequence[str],
    candidates: Grid,
    settings: PropagationSettings,
    mode: Mode,
    gate: GateSettings | None,
    limit: int | None,
    storage: ValueStorage = DEFAULT_STORAGE,
) -> None:
    """A RAS run on ``candidates`` before anything is allocated: the values (kept as ``storage`` says), the
    candidate states, the batch
    (candidates x draws rows), robust mode's held-step frames and the gate's scenario rows against ``limit``
    bytes; then Algorithm 1's steps against :data:`~neural_ras.budgets.MAX_STEPS` (the step's default is
    computed only once the memory is known to fit)."""
    n, nodes = problem.dynamics.state_dim, problem.grid.num_nodes
    count = candidates.num_nodes
    needs = [*value_needs(problem, names, "grid.shape", storage),
             Need("candidate states", count * n * 8 * 2, "candidates.shape"),
             Need("propagation batch", _rows(problem, names, settings, count * settings.draws),
                  "candidates.shape" if settings.draws == 1 else "candidates.shape or ras.draws")]
    if mode.held_step_margins(settings.acs):
        needs.append(Need("held-step frames",
                          held_step_bytes(FRAME_CACHE, nodes, n, len(names), storage.held_step_bytes),
                          "grid.shape or storage.held_step_bytes"))
    if gate is not None and problem.dynamics.disturbance_dim > 0:
        scenario = math.ceil(SCENARIO_OVERDRAW * gate.scenario_runs)
        needs.append(Need("gate scenario rows", _rows(problem, names, settings, scenario), "gate.scenario_runs"))
    check_memory(needs, limit, f"neural-ras-ras on {count} candidates of {problem.name}")
    check_steps(propagation_steps(problem, mode, settings), "Algorithm 1", "raise ras.delta (null: the mode's step)")


def check_gate_budget(
    problem: Problem, names: Sequence[str], settings: PropagationSettings, accepted: int, adversaries: int,
    gate: GateSettings, limit: int | None,
) -> None:
    """The gate's one batch (``accepted x adversaries`` rows and the scenario rows) against ``limit`` bytes,
    once the accepted set is known."""
    scenario = math.ceil(SCENARIO_OVERDRAW * gate.scenario_runs)
    needs = [Need("gate adversary rows", _rows(problem, names, settings, accepted * adversaries),
                  "gate.adversaries or candidates.shape"),
             Need("gate scenario rows", _rows(problem, names, settings, scenario), "gate.scenario_runs")]
    check_memory(needs, limit, f"the falsification gate on {accepted} accepted states x {adversaries} adversaries")


def check_training_budget(
    batch: int, width: int, depth: int, n: int, steps: int, limit: int | None
) -> None:
    """A training's batch memory (:func:`~neural_ras.budgets.training_bytes`) against ``limit`` bytes and its
    points (``steps x batch``) against :data:`~neural_ras.budgets.MAX_TRAINING_POINTS`."""
    check_memory([Need("training batch", training_bytes(batch, width, depth, n), "sampler.batch_size")], limit,
                 f"a training step of {batch} points")
    check_steps(steps * batch, "the training", "shrink trainer.max_steps or sampler.batch_size",
                bound=MAX_TRAINING_POINTS, unit="collocation points")


def check_proof_budget(problem: Problem, names: Sequence[str], candidates: Grid, settings: ProofSettings,
                       limit: int | None, storage: ValueStorage = DEFAULT_STORAGE) -> None:
    """A sound run before anything is allocated: the values, the candidates, the proof's per-cell bounds on its
    grid and ``I_M``'s (four ``(cells, controls, n)`` float64 arrays each and, split, two per part), a step's
    working arrays (a bound per cell, control and multiplier, and the chunks of ``StepBounds.landing_bound``),
    the controller tables (a byte per cell and held step) and, for the held certificate, its programme's stencil
    and frames against ``limit`` bytes, and the held steps against :data:`~neural_ras.budgets.MAX_STEPS`."""
    n, m = problem.dynamics.state_dim, problem.dynamics.control_dim
    controls = settings.control_levels ** m
    delta = proof_step(problem, candidate_controls(problem.dynamics, settings.control_levels), settings)
    steps = math.ceil((problem.reach_times[-1] + problem.finish_horizon) / delta - 1e-9)
    check_steps(steps, "the proof", "raise proof.held_cells")

    fine, im = (math.prod(CellGrid(problem.grid.refined(f)).shape) for f in (settings.refine, settings.im_refine))
    parts = 0 if settings.split == 1 else 2 * settings.split ** n  # the parts' displacement boxes, at most
    needs = [*value_needs(problem, names, "grid.shape", storage),
             Need("candidate states", candidates.num_nodes * n * 8 * 2, "candidates.shape"),
             Need("proof bounds", (fine + im) * controls * ((4 + parts) * n * 8 + 1), "proof.refine, proof.im_refine, "
                  "proof.split or proof.control_levels"),
             Need("proof step", fine * (16 * n + 8 * controls * (settings.multipliers + 2)) * 8
                  + 8 * CHUNK_ELEMENTS * 8, "proof.refine or proof.multipliers"),
             Need("controller tables", steps * fine, "proof.refine or proof.held_cells")]
    if settings.certificate == "held":
        needs.append(Need("held-step values", programme_bytes(problem, controls) + 4 * problem.grid.num_nodes * 8,
                          "grid.shape, proof.control_levels or proof.certificate=grid"))
    check_memory(needs, limit, f"the proof of {problem.name} on {fine} cells")
