"""Grid values of the shipped problems on coarse grids, solved once per test process and shared by
the test modules that propagate them (never modify what these return)."""

from __future__ import annotations

import dataclasses
import functools

from neural_ras.dynamics import make_dynamics
from neural_ras.grid.settings import SolverSettings
from neural_ras.grid.value_function import GridValueFunction
from neural_ras.ground_truth import compute_problem_values
from neural_ras.problem import Problem, load_problem
from neural_ras.runtime import Runtime


@functools.cache
def coarse_problem(
    name: str, shape: tuple[int, ...], *, rclvf_offset: float | None = None, disturbance_bound: float | None = None
) -> Problem:
    """The shipped problem ``name`` on a grid of ``shape``, with ``rclvf_offset`` and the dynamics'
    ``disturbance_bound`` replaced where given."""
    problem = load_problem(name, {"shape": list(shape)})
    changes: dict = {} if rclvf_offset is None else {"rclvf_offset": rclvf_offset}
    if disturbance_bound is not None:
        params = {**problem.system["params"], "disturbance_bound": disturbance_bound}
        changes["dynamics"] = make_dynamics(problem.system["system"], **params)
        changes["system"] = {**problem.system, "params": params}
    return dataclasses.replace(problem, **changes)


@functools.cache
def coarse_values(
    name: str,
    shape: tuple[int, ...],
    accuracy: str,
    *,
    rclvf_offset: float | None = None,
    disturbance_bound: float | None = None,
    convergence_tol: float = 1e-4,
    reach_avoid: bool = False,
) -> tuple[Problem, dict[str, GridValueFunction]]:
    """:func:`coarse_problem` and every value Algorithm 1 needs (and ``reach_avoid`` if asked), solved
    eagerly at ``accuracy`` with ``convergence_tol`` (per unit time, for the converged kinds)."""
    problem = coarse_problem(name, shape, rclvf_offset=rclvf_offset, disturbance_bound=disturbance_bound)
    settings = SolverSettings(accuracy=accuracy, convergence_tol=convergence_tol)
    return problem, compute_problem_values(problem, settings, reach_avoid=reach_avoid, runtime=Runtime(compile=False))
