"""The fused grid stage shared by every value kind, and the integrator that runs it.

One function computes a TVD-RK stage: all dimensions' upwind derivatives, the Lax-Friedrichs
Hamiltonian, the stage combination, the R-CLVF's ``gamma V`` and the clamp into the kind's bounds
(:func:`neural_ras.grid.time_integration.rk_stage`). Everything that differs between kinds and TVD-RK
orders is a tensor argument, so reach, avoid, reach-avoid, avoid-forever, the R-CLVF and its offset
pass share one stage per dynamics, grid, scheme, dissipation, dtype and device: it is built once,
cached for as long as its dynamics object lives, and ``torch.compile``d at most once per intra-op thread
count (dynamo guards on the thread count, so a run on another count retraces the graph: that is a compile
the cost model weighs and the run's ``compile_seconds`` records like any other) when
:mod:`neural_ras.grid.compilation` says it pays back; on a failure, one warning and eager stages.
"""

from __future__ import annotations

import warnings
import weakref
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import torch
from torch import Tensor

from neural_ras.domain import Grid
from neural_ras.dynamics import ControlAffineDynamics
from neural_ras.grid import compilation
from neural_ras.grid.hamiltonian import GridHamiltonian
from neural_ras.grid.schemes import get_scheme
from neural_ras.grid.settings import SolverSettings
from neural_ras.grid.time_integration import RK_STAGE_WEIGHTS, RhsFunction, check_rk_order, rk_stage
from neural_ras.runtime import Runtime

StageFunction = Callable[..., Tensor]
"""``stage(values, current, dt, weight, gamma, lower, upper) -> Tensor`` (see ``rk_stage``)."""

_compile_warned = False


def _warn_compile_once(err: BaseException) -> None:
    global _compile_warned
    if not _compile_warned:
        warnings.warn(f"torch.compile failed ({type(err).__name__}: {err}); using eager steps", stacklevel=4)
        _compile_warned = True


def make_rhs(ham: GridHamiltonian, grid: Grid, scheme: str) -> RhsFunction:
    """``L(V) = LF(V)``: all dimensions' upwind derivatives and the LF Hamiltonian. ``(*shape) -> (*shape)``."""
    derivative = get_scheme(scheme).function
    spacings = grid.spacings
    periodic = [grid.is_periodic(d) for d in range(grid.ndim)]

    def rhs(values: Tensor) -> Tensor:
        pairs = [derivative(values, d, spacings[d], periodic[d]) for d in range(grid.ndim)]
        return ham.lax_friedrichs([p[0] for p in pairs], [p[1] for p in pairs])

    return rhs


def make_stage(rhs: RhsFunction) -> StageFunction:
    """The eager stage ``(values, current, dt, weight, gamma, lower, upper) -> Tensor`` of ``rhs``."""

    def stage(values: Tensor, current: Tensor, dt: Tensor, weight: Tensor, gamma: Tensor, lower: Tensor,
              upper: Tensor) -> Tensor:
        return rk_stage(rhs, values, current, dt, weight, gamma, lower, upper)

    return stage


def _coefficient_signature(coefficient: Any) -> Any:
    """What a Hamiltonian coefficient bakes into the traced graph: None, its float, or only that it is a field."""
    return "field" if isinstance(coefficient, Tensor) else coefficient


def hamiltonian_signature(ham: GridHamiltonian) -> tuple[Any, ...]:
    """The constants :class:`GridHamiltonian` contributes to a traced stage (fields enter as inputs)."""
    sig = _coefficient_signature
    return (
        ham.dissipation,
        tuple(sig(c) for c in ham.drift),
        tuple(tuple(sig(c) for c in column) for column in ham.control),
        tuple(tuple(sig(c) for c in column) for column in ham.disturbance),
        tuple(ham.control_box),
        tuple(ham.disturbance_box),
        tuple(sig(a) for a in ham.alpha),
    )


@dataclass
class SharedStage:
    """One dynamics' stage on one grid (every kind, every TVD-RK order): eager, and compiled once it paid.

    Attributes:
        eager: the eager stage.
        unit_dt: the CFL step at CFL number 1 (``GridHamiltonian.time_step(1.0)``).
        key: the compiled graph's key in the persistent cache index.
        ndim, nodes, scheme: what the cost model needs.
        compiled: the compiled stage, None until first compiled (or when compiling failed).
        threads: the intra-op thread counts it has been compiled for in this process.
        failed: compiling was tried and failed (never tried again).
    """

    eager: StageFunction
    unit_dt: float
    key: str
    ndim: int
    nodes: int
    scheme: str
    compiled: StageFunction | None = None
    threads: set[int] = field(default_factory=set)
    failed: bool = False

    def ready(self, threads: int) -> bool:
        """Whether the compiled stage serves ``threads`` intra-op threads without compiling again."""
        return self.compiled is not None and threads in self.threads

    def compile(self, like: Tensor, runtime: Runtime) -> tuple[bool, float, str]:
        """Compile for torch's current thread count and run once on example inputs shaped like ``like`` (no two
        of them aliased, as in every later call). Returns ``(compiled, seconds, cache)``; on failure warns once
        and keeps eager stages."""
        scalar = like.new_zeros(1)
        example = (like.new_zeros(like.shape), like.new_zeros(like.shape), scalar, scalar.clone(), scalar.clone(),
                   torch.full_like(like, -torch.inf), torch.full_like(like, torch.inf))
        done = compilation.compile_graph(
            self.key, lambda: self.compiled or torch.compile(compilation.fresh_function(self.eager), dynamic=False),
            example, runtime)
        if done.fn is None:
            _warn_compile_once(done.error)
            self.failed = True
            return False, done.seconds, done.cache
        self.compiled = done.fn
        self.threads.add(torch.get_num_threads())
        return True, done.seconds, done.cache


_STAGES: weakref.WeakKeyDictionary[ControlAffineDynamics, dict[tuple[Any, ...], SharedStage]]
_STAGES = weakref.WeakKeyDictionary()
"""Built (and possibly compiled) stages per dynamics object, reused by every later solve on the same grid."""


def shared_stage(dynamics: ControlAffineDynamics, grid: Grid, settings: SolverSettings) -> SharedStage:
    """The cached stage of ``dynamics`` on ``grid`` with the settings' scheme, dissipation, dtype and device."""
    scheme, dtype = settings.resolved_scheme, settings.torch_dtype
    key = (grid, scheme, settings.dissipation, dtype, settings.device)
    cache = _STAGES.setdefault(dynamics, {})
    if key not in cache:
        ham = GridHamiltonian(dynamics, grid, settings.dissipation, dtype, settings.device)
        graph = compilation.graph_key("stage", type(dynamics).__qualname__, hamiltonian_signature(ham), grid.lo,
                                      grid.hi, grid.shape, grid.periodic_dims, scheme, str(dtype), settings.device)
        cache[key] = SharedStage(make_stage(make_rhs(ham, grid, scheme)), ham.time_step(1.0), graph, grid.ndim,
                                 grid.num_nodes, scheme)
    return cache[key]


@dataclass
class Integrator:
    """A run's step: the shared stage with this kind's bounds, ``gamma`` and TVD-RK order, the CFL step
    length, and the compile decision (:meth:`plan`).

    Attributes:
        stage: the shared stage.
        runtime: the run's runtime (its ``compile`` policy: True, False or ``"auto"``, and cache folder).
        order, scheme: the TVD-RK order and spatial scheme.
        lower, upper: the bounds of each step's result (``(*shape)``; ``-inf`` / ``+inf`` where a kind has none).
        gamma: the R-CLVF's decay rate as a 1-element tensor (0 for the other kinds).
        max_dt: the CFL step.
        compile_seconds: seconds this run spent compiling.
        decision: how the compile decision went (for ``meta``).
    """

    stage: SharedStage
    runtime: Runtime
    order: int
    scheme: str
    lower: Tensor
    upper: Tensor
    gamma: Tensor
    max_dt: float
    compile_seconds: float = 0.0
    decision: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        like = self.lower
        self._weights = [like.new_full((1,), a) for a in RK_STAGE_WEIGHTS[self.order]]
        self._free = (torch.full_like(like, -torch.inf), torch.full_like(like, torch.inf))
        self._unused = torch.zeros_like(like)
        self._steps_done = 0
        self._threads = torch.get_num_threads()

    @property
    def compiled(self) -> bool:
        """Whether this run's steps use the compiled stage (never with ``compile=False``; only where it was
        compiled for the thread count the run is on, torch's count at :meth:`plan`)."""
        return self.runtime.compile is not False and self.stage.ready(self._threads)

    def costs(self) -> compilation.CompileCosts:
        """The modelled costs of one step and of compiling the stage now (0 s when compiled in this process
        for this thread count)."""
        eager, compiled = compilation.step_costs(self.scheme, self.order, self.stage.ndim, self.stage.nodes)
        if self.compiled:
            return compilation.CompileCosts(eager, compiled, 0.0, "in-process")
        cache = compilation.cache_state(self.stage.key, self.runtime)
        seconds = compilation.compile_seconds(self.scheme, self.stage.ndim, cache)
        return compilation.CompileCosts(eager, compiled, seconds, cache)

    def plan(self, steps: float) -> None:
        """Compile now when ``compile=True``, or under ``"auto"`` when compiling pays back over ``steps`` more
        steps (:func:`neural_ras.grid.compilation.pays_back`); the decision lands in :attr:`decision`. The run's
        steps are on torch's thread count now."""
        self._threads = torch.get_num_threads()
        policy = self.runtime.compile
        if self.compiled or policy is False or self.stage.failed:
            if not self.decision:
                self.decision = {"policy": policy, "compiled_at_step": 0 if self.compiled else None}
            return
        costs = self.costs()
        wanted = policy is True or compilation.pays_back(costs, steps)
        self.decision = {"policy": policy, "planned_steps": steps, "modelled": costs.to_json(),
                         "compiled_at_step": None}
        if wanted:
            ok, seconds, cache = self.stage.compile(self.lower, self.runtime)
            self.compile_seconds += seconds
            self.decision.update(compiled_at_step=self._steps_done if ok else None, cache=cache,
                                 compile_s=seconds)

    def step(self, values: Tensor, dt: Tensor) -> Tensor:
        """One full TVD-RK step of ``dt`` (a 1-element tensor), its result clamped into ``[lower, upper]``."""
        fn = self.stage.compiled if self.compiled else self.stage.eager
        if values is self.lower or values is self.upper:
            values = values.clone()  # aliased inputs would make torch.compile trace a second graph
        current = values
        last = len(self._weights) - 1
        for k, weight in enumerate(self._weights):
            lower, upper = (self.lower, self.upper) if k == last else self._free
            current = fn(self._unused if k == 0 else values, current, dt, weight, self.gamma, lower, upper)
        self._steps_done += 1
        return current


def integrator(
    dynamics: ControlAffineDynamics,
    grid: Grid,
    settings: SolverSettings,
    *,
    lower: Tensor | None,
    upper: Tensor | None,
    runtime: Runtime,
    gamma: float = 0.0,
) -> Integrator:
    """The step of one run: ``lower`` / ``upper`` bound each step's result (None: unbounded), ``gamma`` the
    R-CLVF's decay, ``runtime`` its compile policy; the CFL step is ``settings.cfl`` times the stage's, and at
    most ``cfl / gamma``."""
    order = check_rk_order(settings.resolved_rk_order)
    stage = shared_stage(dynamics, grid, settings)
    like = lower if lower is not None else upper
    if like is None:
        like = torch.zeros(grid.shape, dtype=settings.torch_dtype, device=settings.device)
    lo = lower if lower is not None else torch.full_like(like, -torch.inf)
    hi = upper if upper is not None else torch.full_like(like, torch.inf)
    max_dt = settings.cfl * stage.unit_dt
    if gamma > 0:
        max_dt = min(max_dt, settings.cfl / gamma)
    return Integrator(stage, runtime, order, stage.scheme, lo, hi, like.new_full((1,), gamma), max_dt)
