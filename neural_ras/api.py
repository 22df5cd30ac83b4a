"""The Python front door: a problem from YAML or from Python, its grid values, its RAS set in either mode,
networks trained, loaded and certified, and figures, each one call. The command-line tools run the same
steps (:mod:`neural_ras.certification.runs`); these functions take settings objects, never read a config.

    import neural_ras as nr

    problem = nr.load_problem("paper_di3", grid={"shape": [101, 101]})
    values = nr.solve(problem)                # the values the problem's mode reads (robust: a disturbance input)
    run = nr.ras_set(problem, values)         # Algorithm 1 on the candidates; robust mode: the gate as well
    print(int(run.result.accepted.sum()), run.certificate())
    nr.ras_figure(problem, run).savefig("ras.png")

A system of one's own is a :class:`~neural_ras.dynamics.ControlAffineDynamics` subclass (``drift``,
``control_matrix``, ``disturbance_matrix``) and :func:`define_problem` builds its task (README, "Defining a
system"). Conventions are the library's: states ``(N, n)``, value time ``t <= 0``, ``V <= 0`` is good.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import torch
from matplotlib.figure import Figure
from torch import Tensor

from neural_ras.certification.gate import GateSettings
from neural_ras.certification.neural_runs import rclvf_at_network_offset
from neural_ras.certification.proof import ProofRun, ProofSettings, ProvenController, prove_run
from neural_ras.certification.runs import RASRun, gate_run, grid_run, neural_run
from neural_ras.certification.settings import CertificationSettings, NeuralRunSettings
from neural_ras.controller import ACSController
from neural_ras.controller_spec import ControllerSpec
from neural_ras.domain import Grid
from neural_ras.dynamics import ControlAffineDynamics, make_dynamics, register_system
from neural_ras.grid.settings import SolverSettings
from neural_ras.grid.value_function import GridValueFunction
from neural_ras.ground_truth import compute_problem_values, load_grid_values
from neural_ras.metrics import (
    GridReference,
    VerificationReport,
    compare_on_reference,
    reference_from_value_function,
    slice_times,
)
from neural_ras.neural.runs import load_neural_values
from neural_ras.neural.value_function import NeuralValueFunction
from neural_ras.plotting.ras import ras_figure as _ras_figure
from neural_ras.plotting.values import draw_problem_sets
from neural_ras.plotting.verification import plot_ras_overlap
from neural_ras.plotting.verification import verification_figure as _verification_figure
from neural_ras.problem import Problem
from neural_ras.problem import load_problem as _load_problem
from neural_ras.propagation import EmptyIMError, PropagationSettings, compute_im_level
from neural_ras.propagation.modes import AUTO, resolve_mode
from neural_ras.runtime import DEFAULT_RUNTIME, Runtime
from neural_ras.sets import Ball, Box, ImplicitSet, make_set
from neural_ras.value import ValueFunction

SetSpec = ImplicitSet | Mapping[str, Any]
"""A set: an :class:`~neural_ras.sets.ImplicitSet` or its YAML form (``{"type": "ball", "center": [0, 0],
"radius": 0.5}``, :func:`~neural_ras.sets.make_set`)."""


def load_problem(name_or_path: str | Path, *, grid: Mapping[str, Any] | None = None) -> Problem:
    """A shipped problem by name (``"paper_di1"``) or a problem YAML file, with ``grid`` overrides of its
    grid (``{"shape": [101, 101]}``, ``lo``, ``hi``)."""
    return _load_problem(name_or_path, grid)


def _set(spec: SetSpec) -> ImplicitSet:
    return spec if isinstance(spec, ImplicitSet) else make_set(spec)


def define_problem(
    dynamics: ControlAffineDynamics,
    *,
    targets: Sequence[SetSpec],
    reach_times: Sequence[float],
    poi: Sequence[float],
    grid: Grid | Mapping[str, Any],
    gamma: float,
    hat_gamma: float,
    forever_obstacle: SetSpec | None = None,
    obstacles: Sequence[SetSpec] = (),
    avoid_times: Sequence[float] = (0.0,),
    name: str = "custom",
    **more: Any,
) -> Problem:
    """A RAS problem from Python: ``dynamics``, ``targets`` with forward-time ``reach_times`` (``[0, t_1, ...]``),
    the ``poi`` to stabilize to, the ``grid`` (a :class:`~neural_ras.domain.Grid` or ``{"lo", "hi", "shape"}``,
    periodic dims from the dynamics), the R-CLVF rates ``gamma > hat_gamma >= 0``, an obstacle avoided for all
    time and windowed ones with their ``avoid_times``. ``more``: any other :class:`~neural_ras.problem.Problem`
    field (``norm_dims``, ``frame_dt``, ``finish_horizon``, ``candidates``, ``rclvf_offset``, ...)."""
    if not isinstance(grid, Grid):
        grid = Grid(tuple(grid["lo"]), tuple(grid["hi"]), tuple(grid["shape"]), tuple(dynamics.periodic_dims))
    more.setdefault("norm_dims", tuple(range(dynamics.state_dim)))
    return Problem(
        name=name, dynamics=dynamics, targets=tuple(_set(s) for s in targets), reach_times=tuple(reach_times),
        obstacles=tuple(_set(s) for s in obstacles), avoid_times=tuple(avoid_times),
        forever_obstacle=None if forever_obstacle is None else _set(forever_obstacle), poi=tuple(poi),
        gamma=gamma, hat_gamma=hat_gamma, grid=grid, **more,
    )


def solve(
    problem: Problem,
    mode: str = AUTO,
    *,
    names: Sequence[str] | None = None,
    solver: SolverSettings | None = None,
    folder: str | Path | None = None,
    runtime: Runtime = DEFAULT_RUNTIME,
) -> dict[str, GridValueFunction]:
    """The grid values a run in ``mode`` reads (``auto``: robust with a disturbance input, else paper; or the
    ``names`` given; a chained value brings the values it is chained to), solved with ``solver`` (default:
    WENO5, TVD-RK3) on ``runtime``. With ``folder``, the files there whose fingerprint matches are read and the
    others solved and saved there (``neural-ras-grid``'s layout). The values come in the order asked, the ones
    they are chained to after them."""
    names = list(names) if names is not None else resolve_mode(mode, problem).value_names()
    solver = solver or SolverSettings()
    if folder is not None:
        return load_grid_values(problem, folder, names, solver, runtime)
    solved = compute_problem_values(problem, solver, names=names, runtime=runtime)
    return {**{name: solved[name] for name in names}, **solved}


def _candidates(problem: Problem, candidates: Grid | Sequence[int] | Tensor | None) -> tuple[Tensor, Grid | None]:
    """``(states (N, n), grid)`` of the candidates: the problem's candidate grid (None), that grid's box at a
    ``shape``, a :class:`~neural_ras.domain.Grid`, or states ``(N, n)`` (no grid)."""
    if isinstance(candidates, Tensor):
        return candidates.to(torch.float64), None
    grid = problem.candidate_grid()
    if isinstance(candidates, Grid):
        grid = candidates
    elif candidates is not None:
        grid = Grid(grid.lo, grid.hi, tuple(int(s) for s in candidates), grid.periodic_dims)
    return grid.states(dtype=torch.float64).reshape(-1, problem.dynamics.state_dim), grid


def _settings(settings: PropagationSettings | None, mode: str | None) -> PropagationSettings:
    settings = settings or PropagationSettings()
    return settings if mode is None else dataclasses.replace(settings, mode=mode)


def _finished(run: RASRun, grid: Grid | None, gate: GateSettings | bool | None) -> RASRun:
    """``run`` gated where it is to be (:attr:`RASRun.gated`; ``gate=False`` skips it, a
    :class:`GateSettings` sets it), with its candidate grid."""
    run.candidates = grid
    if gate is not False and run.gated:
        gate_run(run, gate if isinstance(gate, GateSettings) else None)
    return run


def ras_set(
    problem: Problem,
    values: Mapping[str, GridValueFunction],
    *,
    mode: str | None = None,
    candidates: Grid | Sequence[int] | Tensor | None = None,
    settings: PropagationSettings | None = None,
    gate: GateSettings | bool | None = None,
    track: bool = True,
) -> RASRun:
    """Algorithm 1 on the candidates (default: the problem's candidate grid; a shape, a Grid or states) with the
    grid ``values`` in ``mode`` (default ``settings.mode``, ``auto``), then the falsification gate where the
    mode gates (robust); ``track``: record the problem's named trajectories. :meth:`RASRun.certificate` says
    what the accepted states passed."""
    states, grid = _candidates(problem, candidates)
    named = {ns.name: ns.state for ns in problem.named_states} if track else None
    return _finished(grid_run(problem, values, states, _settings(settings, mode), named), grid, gate)


def prove(
    problem: Problem,
    values: Mapping[str, GridValueFunction],
    *,
    candidates: Grid | Sequence[int] | Tensor | None = None,
    settings: ProofSettings | None = None,
) -> ProofRun:
    """Sound mode: prove robust mode's grid ``values`` (``nr.solve(problem, "sound")``) for every disturbance
    signal and keep the candidates proven (default: the problem's candidate grid; a shape, a Grid or states).
    :meth:`ProofRun.certificate` says what the proof rests on."""
    states, _ = _candidates(problem, candidates)
    return prove_run(problem, values, states, settings or ProofSettings())


def load_controller(run_dir: str | Path) -> ACSController | ProvenController:
    """The controller a ``neural-ras-ras`` run in ``run_dir`` certified: the proven table of a sound run
    (:class:`~neural_ras.certification.proof.ProvenController`), else the ACS controller."""
    if ControllerSpec.load(run_dir).mode == "sound":
        return ProvenController.from_ras_run(run_dir)
    return ACSController.from_ras_run(run_dir)


def load_networks(
    problem: Problem, folder: str | Path, mode: str = AUTO, *, checkpoint: str = "best"
) -> dict[str, NeuralValueFunction]:
    """The trained networks of the values a run in ``mode`` reads, ``<folder>/<name>/`` each (``neural-ras-train
    value=paper`` or ``value=robust`` writes them), from their ``checkpoint`` (``best`` or ``last``)."""
    return load_neural_values(problem, folder, checkpoint, names=resolve_mode(mode, problem).value_names())


def train(
    problem_name: str, names: Sequence[str], folder: str | Path, overrides: Sequence[str] = (),
    per_value: Mapping[str, Sequence[str]] | None = None,
) -> dict[str, Path]:
    """Train ``names`` of a shipped problem into ``<folder>/<name>`` with ``neural-ras-train``'s config (its
    experiment config ``<problem>_<name>`` where one ships, then Hydra ``overrides`` and ``per_value[name]``)."""
    from neural_ras.workflows.train import train_runs

    return train_runs(problem_name, folder, names, overrides, per_value)


def certify(
    problem: Problem,
    networks: Mapping[str, ValueFunction],
    values: Mapping[str, GridValueFunction],
    *,
    mode: str | None = None,
    candidates: Grid | Sequence[int] | Tensor | None = None,
    settings: PropagationSettings | None = None,
    options: NeuralRunSettings | None = None,
    certification: CertificationSettings | None = None,
    gate: GateSettings | bool | None = None,
    compare_grid: bool = True,
) -> RASRun:
    """The networks' RAS set, every state cross-checked against the grid ``values`` of the same names
    (``neural-ras-ras source=neural``'s run: the sampling buffer and stabilize rate of ``options``), then the
    gate where it applies; ``run.extra["certification"]`` reports what the checks changed and, with
    ``compare_grid``, the overlap with the grid-only set."""
    states, grid = _candidates(problem, candidates)
    run = neural_run(problem, networks, values, states, _settings(settings, mode), certification=certification,
                     options=options, compare_grid=compare_grid)
    return _finished(run, grid, gate)


def _reference(value: GridValueFunction, problem: Problem, slices: int, level: float | None) -> GridReference:
    """The grid value at its nodes and ``slices`` value times, compared at ``level`` (None: 0, the grid's ``I_M``
    level for an R-CLVF: an :class:`~neural_ras.propagation.EmptyIMError` where there is none)."""
    if level is None:
        level = compute_im_level(problem, value) if value.kind == "rclvf" else 0.0
    times = slice_times(value.horizon, slices)
    return reference_from_value_function(value, value.grid, times, level=level, name=value.meta.get("name"))


def compare(
    network: ValueFunction, value: GridValueFunction, problem: Problem, *, slices: int = 3,
    level: float | None = None,
) -> VerificationReport:
    """A network against the grid value of the same name at the grid's nodes, per value-time slice (IoU, false
    safe, errors), at ``level`` (None: 0, the grid's ``I_M`` level for an R-CLVF)."""
    return compare_on_reference(network, _reference(value, problem, slices, level))


def at_network_offset(
    problem: Problem, values: Mapping[str, GridValueFunction], networks: Mapping[str, ValueFunction],
    solver: SolverSettings | None = None,
) -> dict[str, GridValueFunction]:
    """``values`` with the grid R-CLVF solved again at the networks' R-CLVF offset ``a`` where it differs (a
    network keeps the offset of its training reference), so that a comparison is of one function."""
    return rclvf_at_network_offset(problem, values, networks, solver or SolverSettings())


def verification_figure(
    network: ValueFunction, value: GridValueFunction, problem: Problem, *, slices: int = 3,
    level: float | None = None, title: str | None = None,
) -> Figure:
    """The network's level sets over the grid value's (at ``level``, as :func:`compare`), and their error map, at
    ``slices`` value times."""
    reference = _reference(value, problem, slices, level)
    grid = reference.grid
    nodes = grid.states(torch.float64).reshape(-1, grid.ndim)
    frames = torch.stack([torch.as_tensor(network.value(nodes, float(t))).reshape(grid.shape)
                          for t in reference.times])
    return _verification_figure(reference, frames, title or f"{problem.name}: {reference.name}")


def overlap_figure(problem: Problem, run: RASRun) -> Figure:
    """A certified run's set against the grid-only one on its candidate grid (needs ``compare_grid``)."""
    import matplotlib.pyplot as plt

    if run.grid_result is None or run.candidates is None:
        raise ValueError("an overlap figure needs a certified run on a candidate grid with compare_grid=True")
    fig, ax = plt.subplots(figsize=(5.5, 5))
    plot_ras_overlap(run.candidates, run.grid_result.accepted, run.result.accepted, ax=ax)
    draw_problem_sets(problem, ax)
    iou = run.extra["certification"]["iou"]
    ax.set_title(f"{problem.name}: certified neural RAS set vs grid (IoU {iou:.3f})")
    return fig


def ras_figure(problem: Problem, run: RASRun, title: str | None = None) -> Figure:
    """The paper-style figure of a run on a candidate grid (the set, targets, obstacles, ``I_M``, trajectories)."""
    if run.candidates is None:
        raise ValueError("the run's candidates were states, not a grid: a figure needs candidates=<Grid or shape>")
    return _ras_figure(problem, run.result, run.candidates, run.values, title)


__all__ = [
    "Ball",
    "Box",
    "CertificationSettings",
    "ControlAffineDynamics",
    "EmptyIMError",
    "GateSettings",
    "Grid",
    "NeuralRunSettings",
    "Problem",
    "ProofSettings",
    "PropagationSettings",
    "RASRun",
    "Runtime",
    "SolverSettings",
    "at_network_offset",
    "certify",
    "compare",
    "define_problem",
    "load_controller",
    "load_networks",
    "load_problem",
    "make_dynamics",
    "overlap_figure",
    "prove",
    "ras_figure",
    "ras_set",
    "register_system",
    "solve",
    "train",
    "verification_figure",
]
