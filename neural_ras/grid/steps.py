"""The fused grid step: all dimensions' upwind derivatives, the Lax-Friedrichs Hamiltonian, a TVD-RK
step and the post-processing of a value kind in one function, optionally ``torch.compile``d (falling
back to eager execution, with one warning, when compilation is unavailable or fails), built once per
dynamics object, grid and configuration and cached.
"""

from __future__ import annotations

import types
import warnings
import weakref
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

from neural_ras.domain import Grid
from neural_ras.dynamics import ControlAffineDynamics
from neural_ras.grid.hamiltonian import GridHamiltonian
from neural_ras.grid.schemes import get_scheme
from neural_ras.grid.settings import SolverSettings
from neural_ras.grid.time_integration import RhsFunction, StepFunction, check_rk_order, tvd_rk_step

POST_KINDS = ("upper", "lower", "between")
"""Post-processing after each step: ``upper`` ``min(V, r)``; ``lower`` ``max(V, c)``; ``between``
``max(c, min(r, V))`` (fields passed in that order: ``r`` then ``c``)."""

_compile_warned = False


def _warn_compile_once(err: BaseException) -> None:
    global _compile_warned
    if not _compile_warned:
        warnings.warn(f"torch.compile failed ({type(err).__name__}: {err}); using eager steps", stacklevel=3)
        _compile_warned = True


def make_rhs(ham: GridHamiltonian, grid: Grid, scheme: str, gamma: float = 0.0) -> RhsFunction:
    """``L(V) = LF(V) + gamma V``: all dimensions' upwind derivatives and the LF Hamiltonian
    (``gamma = 0`` except for the R-CLVF). ``(*shape) -> (*shape)``."""
    derivative = get_scheme(scheme).function
    spacings = grid.spacings
    periodic = [grid.is_periodic(d) for d in range(grid.ndim)]

    def rhs(values: Tensor) -> Tensor:
        pairs = [derivative(values, d, spacings[d], periodic[d]) for d in range(grid.ndim)]
        out = ham.lax_friedrichs([p[0] for p in pairs], [p[1] for p in pairs])
        return out + gamma * values if gamma != 0.0 else out

    return rhs


def make_step(rhs: RhsFunction, order: int, post: str) -> StepFunction:
    """The eager fused step ``(values, dt, *fields) -> post(TVD-RK(values))`` (see :data:`POST_KINDS`)."""
    if post not in POST_KINDS:
        raise ValueError(f"unknown post-processing {post!r}; expected one of {list(POST_KINDS)}")
    check_rk_order(order)

    def step(values: Tensor, dt: Tensor, *fields: Tensor) -> Tensor:
        new = tvd_rk_step(rhs, values, dt, order)
        if post == "upper":
            return torch.minimum(new, fields[0])
        if post == "lower":
            return torch.maximum(new, fields[0])
        return torch.maximum(fields[1], torch.minimum(fields[0], new))

    return step


def _fresh_function(fn: Callable[..., Tensor]) -> Callable[..., Tensor]:
    """A copy of ``fn`` with its own code object, so that torch.compile's per-code-object cache (and its
    recompilation limit) is not shared between steps built for different grids or dynamics."""
    return types.FunctionType(fn.__code__.replace(), fn.__globals__, fn.__name__, fn.__defaults__, fn.__closure__)


def compile_step(step: StepFunction, values: Tensor, fields: Sequence[Tensor]) -> tuple[StepFunction, bool]:
    """``torch.compile`` a step and run it once on example inputs; on failure warn once and return
    the eager step. Returns ``(step, compiled)``."""
    try:
        compiled = torch.compile(_fresh_function(step), dynamic=False)
        compiled(values, torch.zeros((), dtype=values.dtype, device=values.device), *fields)
    except Exception as err:  # any backend failure (no compiler, unsupported op, ...) -> eager
        _warn_compile_once(err)
        return step, False
    return compiled, True


@dataclass
class Integrator:
    """Everything a run needs: the step, the CFL step length and how it was built (compiled or not,
    scheme, TVD-RK order)."""

    step: StepFunction
    max_dt: float
    compiled: bool
    scheme: str
    rk_order: int


_STEPS: weakref.WeakKeyDictionary[ControlAffineDynamics, dict[tuple[Any, ...], tuple[StepFunction, bool, float]]]
_STEPS = weakref.WeakKeyDictionary()
"""Built (and possibly compiled) steps per dynamics object, reused by later solves on the same grid."""


def integrator(
    dynamics: ControlAffineDynamics,
    grid: Grid,
    settings: SolverSettings,
    *,
    post: str,
    initial: Tensor,
    fields: Sequence[Tensor],
    gamma: float = 0.0,
) -> Integrator:
    """The fused step for this configuration (built and compiled once) and its CFL step."""
    scheme, order = settings.resolved_scheme, settings.resolved_rk_order
    want = settings.wants_compile(grid)
    key = (grid, scheme, order, settings.dissipation, initial.dtype, str(initial.device), gamma, post, want)
    cache = _STEPS.setdefault(dynamics, {})
    if key not in cache:
        ham = GridHamiltonian(dynamics, grid, settings.dissipation, initial.dtype, initial.device)
        step = make_step(make_rhs(ham, grid, scheme, gamma), order, post)
        compiled = False
        if want:
            step, compiled = compile_step(step, initial, fields)
        cache[key] = (step, compiled, ham.time_step(1.0))
    step, compiled, unit_dt = cache[key]
    max_dt = settings.cfl * unit_dt
    if gamma > 0:
        max_dt = min(max_dt, settings.cfl / gamma)
    return Integrator(step, max_dt, compiled, scheme, order)
