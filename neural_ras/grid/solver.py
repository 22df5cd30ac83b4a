"""Grid Hamilton-Jacobi solver: the ground truth the rest of neural_ras is checked against.

All kinds live in the paper's value time ``t <= 0`` (terminal time 0) and are integrated backwards
as time-to-go ``tau = -t`` with ``V_tau = H(x, grad V)`` (``H = min_u max_d grad V . x'``; the
controller minimises, the disturbance maximises), upwind derivatives, Lax-Friedrichs dissipation and
TVD Runge-Kutta steps limited by the CFL number. After every full step:

* ``reach``: ``V <- min(V, r)`` from ``V = r`` (``V <= 0``: the target can be reached by the deadline);
* ``avoid``: ``V <- max(V, c)`` from ``V = c`` (``V <= 0``: the obstacle can be avoided);
* ``avoid_forever``: the avoid VI run until converged;
* ``reach_avoid``: the paper's HJI-VI (eq. HJIPDE), ``V <- max(c, min(r, V))`` from ``max(r, c)``;
* ``rclvf``: ``V_tau = H + gamma V``, ``V <- max(V, h)`` from ``V = h`` with ``h = ||x - p|| - a``, run
  until converged; values reaching ``divergence_cap`` are frozen there and count as outside ``D_gamma``.
  ``a`` is the minimum of the ``gamma = 0`` value of ``l = ||x - p||`` (0 for a stabilizable POI) plus
  a numerical allowance ``offset_margin`` (:func:`solve_rclvf`).

A run is *converged* once the sup-norm change of the (non-frozen) values (for the offset pass: of their
minimum) over one check interval (``frame_dt``, at least ``MIN_CHECK_STEPS`` CFL steps and
``MIN_CHECK_TIME``), divided by that interval, falls below ``convergence_tol``; ``converged_at`` is the
time-to-go reached then.

The per-stage work (all dimensions' upwind derivatives, the LF Hamiltonian and the RK stage
combination) is one function, compiled with ``torch.compile`` when asked (falling back to eager
execution, with one warning, when compilation is unavailable or fails).
"""

from __future__ import annotations

import itertools
import math
import time
import types
import warnings
import weakref
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, fields
from typing import Any

import torch
from torch import Tensor

from neural_ras.dynamics import ControlAffineDynamics
from neural_ras.grid.boundary import warn_if_touches_edge
from neural_ras.grid.grid import Grid
from neural_ras.grid.hamiltonian import DISSIPATIONS, GridHamiltonian
from neural_ras.grid.schemes import get_scheme
from neural_ras.grid.time_integration import RhsFunction, StepFunction, advance, check_rk_order, tvd_rk_step
from neural_ras.grid.value_function import GridValueFunction
from neural_ras.problem import Problem

ACCURACY_PRESETS: dict[str, tuple[str, int]] = {
    "low": ("upwind1", 1),
    "medium": ("eno2", 2),
    "high": ("weno3", 3),
    "very_high": ("weno5", 3),
}
DTYPES: dict[str, torch.dtype] = {"float64": torch.float64, "float32": torch.float32}
MIN_CHECK_STEPS = 20
"""Converged kinds compare values at least this many CFL steps apart."""
MIN_CHECK_TIME = 1.0
"""... and at least this much time-to-go apart: ENO/WENO stencil switching leaves a bounded chatter
(about ``1e-5`` on the double integrators) that over 20 CFL steps alone reads as a rate above the default
tolerance, so that a converged R-CLVF ran on to ``max_horizon``."""
AUTO_COMPILE_MIN_NODES = 20_000
"""``compile="auto"`` compiles grids with at least this many nodes (smaller ones run faster eager)."""


@dataclass(frozen=True)
class SolverSettings:
    """Numerical settings of the grid solver (validated on construction).

    Attributes:
        accuracy: preset for ``(scheme, rk_order)``: ``low`` (upwind1, 1), ``medium`` (eno2, 2),
            ``high`` (weno3, 3), ``very_high`` (weno5, 3).
        scheme, rk_order: override the preset's spatial scheme / TVD-RK order.
        dissipation: Lax-Friedrichs ``"global"`` (max over the grid) or ``"local"`` (per node).
        cfl: CFL number in ``(0, 1]``.
        dtype: ``"float64"`` or ``"float32"`` (a torch dtype is accepted and stored by name).
        device: torch device string (``"cpu"``, ``"cuda"``, ...).
        compile: ``True``, ``False`` or ``"auto"`` (compile grids of ``>= AUTO_COMPILE_MIN_NODES`` nodes).
        convergence_tol: sup-norm change per unit time below which converged kinds stop.
        max_horizon: the longest time-to-go a converged kind may run.
        divergence_cap: R-CLVF values reaching it are frozen there (outside ``D_gamma``).
        offset_margin: the numerical allowance added to a computed R-CLVF offset, ``a = min V_0 +
            offset_margin`` (see :func:`solve_rclvf`); None uses ``OFFSET_MARGIN_CELLS`` times the grid
            resolution of ``l``. Not used when the offset is given.
    """

    accuracy: str = "very_high"
    scheme: str | None = None
    rk_order: int | None = None
    dissipation: str = "global"
    cfl: float = 0.75
    dtype: str = "float64"
    device: str = "cpu"
    compile: bool | str = "auto"
    convergence_tol: float = 1e-4
    max_horizon: float = 100.0
    divergence_cap: float = 100.0
    offset_margin: float | None = None

    def __post_init__(self) -> None:
        if isinstance(self.dtype, torch.dtype):
            names = {v: k for k, v in DTYPES.items()}
            if self.dtype not in names:
                raise ValueError(f"dtype {self.dtype} not supported; expected one of {list(DTYPES)}")
            object.__setattr__(self, "dtype", names[self.dtype])
        if self.accuracy not in ACCURACY_PRESETS:
            raise ValueError(f"unknown accuracy {self.accuracy!r}; expected one of {list(ACCURACY_PRESETS)}")
        if self.scheme is not None:
            get_scheme(self.scheme)
        if self.rk_order is not None:
            check_rk_order(self.rk_order)
        if self.dissipation not in DISSIPATIONS:
            raise ValueError(f"unknown dissipation {self.dissipation!r}; expected one of {list(DISSIPATIONS)}")
        if not (isinstance(self.cfl, (int, float)) and 0 < self.cfl <= 1):
            raise ValueError(f"cfl must be in (0, 1], got {self.cfl!r}")
        if self.dtype not in DTYPES:
            raise ValueError(f"dtype {self.dtype!r} not supported; expected one of {list(DTYPES)}")
        if not isinstance(self.device, str):
            object.__setattr__(self, "device", str(self.device))
        try:
            torch.device(self.device)
        except RuntimeError as err:
            raise ValueError(f"bad device {self.device!r}: {err}") from err
        if self.compile not in (True, False, "auto"):
            raise ValueError(f"compile must be True, False or 'auto', got {self.compile!r}")
        for name in ("convergence_tol", "max_horizon", "divergence_cap"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and value > 0 and math.isfinite(value)):
                raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
        margin = self.offset_margin
        if margin is not None and not (
            isinstance(margin, (int, float)) and not isinstance(margin, bool) and margin >= 0 and math.isfinite(margin)
        ):
            raise ValueError(f"offset_margin must be a finite number >= 0 or None, got {margin!r}")

    @property
    def resolved_scheme(self) -> str:
        """The spatial scheme used (override or preset)."""
        return self.scheme if self.scheme is not None else ACCURACY_PRESETS[self.accuracy][0]

    @property
    def resolved_rk_order(self) -> int:
        """The TVD-RK order used (override or preset)."""
        return self.rk_order if self.rk_order is not None else ACCURACY_PRESETS[self.accuracy][1]

    @property
    def torch_dtype(self) -> torch.dtype:
        return DTYPES[self.dtype]

    def wants_compile(self, grid: Grid) -> bool:
        """Whether this grid's stages should be compiled."""
        if self.compile == "auto":
            return grid.num_nodes >= AUTO_COMPILE_MIN_NODES
        return bool(self.compile)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any] | None) -> SolverSettings:
        """Build from a mapping (e.g. a Hydra node); unknown keys raise ValueError."""
        cfg = dict(cfg or {})
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(cfg) - known)
        if unknown:
            raise ValueError(f"solver settings have unknown keys {unknown}; expected some of {sorted(known)}")
        if "dtype" in cfg and not isinstance(cfg["dtype"], str):
            raise ValueError(f"dtype must be given as a string {list(DTYPES)}, got {cfg['dtype']!r}")
        for key in ("cfl", "convergence_tol", "max_horizon", "divergence_cap", "offset_margin"):
            if key in cfg and isinstance(cfg[key], str):
                raise ValueError(f"{key} must be a number, got the string {cfg[key]!r}")
        return cls(**cfg)


# ---- the fused step ---------------------------------------------------------------------------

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
class _Integrator:
    """Everything a run needs: the step, the CFL step length and how it was built."""

    step: StepFunction
    max_dt: float
    compiled: bool
    scheme: str
    rk_order: int


_STEPS: weakref.WeakKeyDictionary[ControlAffineDynamics, dict[tuple[Any, ...], tuple[StepFunction, bool, float]]]
_STEPS = weakref.WeakKeyDictionary()
"""Built (and possibly compiled) steps per dynamics object, reused by later solves on the same grid."""


def _integrator(
    dynamics: ControlAffineDynamics,
    grid: Grid,
    settings: SolverSettings,
    post: str,
    initial: Tensor,
    fields: Sequence[Tensor],
    gamma: float = 0.0,
) -> _Integrator:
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
    return _Integrator(step, max_dt, compiled, scheme, order)


# ---- runs -------------------------------------------------------------------------------------


def _frame_taus(horizon: float, frame_dt: float) -> list[float]:
    """Time-to-go of the stored frames: ``0, frame_dt, ..., horizon`` (the last interval may be shorter)."""
    count = max(1, math.ceil(horizon / frame_dt - 1e-9))
    return [min(k * frame_dt, horizon) for k in range(count)] + [horizon]


def _progress(total: float, enabled: bool, desc: str) -> Any:
    if not enabled:
        return None
    from tqdm.auto import tqdm

    return tqdm(total=total, unit="sim_s", desc=desc, bar_format="{l_bar}{bar}| {n:.3f}/{total_fmt} [{elapsed}]")


def _check_inputs(grid: Grid, dynamics: ControlAffineDynamics, fields_: Mapping[str, Tensor]) -> None:
    if grid.ndim != dynamics.state_dim:
        raise ValueError(f"grid has {grid.ndim} dimensions, the dynamics {dynamics.state_dim}")
    if tuple(grid.periodic_dims) != tuple(dynamics.periodic_dims):
        raise ValueError(
            f"grid periodic_dims {list(grid.periodic_dims)} differ from the dynamics' {list(dynamics.periodic_dims)}"
        )
    for name, values in fields_.items():
        if tuple(values.shape) != grid.shape:
            raise ValueError(f"{name} has shape {tuple(values.shape)}, expected the grid shape {grid.shape}")
        if not bool(torch.isfinite(values).all()):
            raise ValueError(f"{name} has non-finite entries")


def _check_times(horizon: float | None, frame_dt: float) -> None:
    if not (frame_dt > 0 and math.isfinite(frame_dt)):
        raise ValueError(f"frame_dt must be a finite number > 0, got {frame_dt!r}")
    if horizon is not None and not (horizon > 0 and math.isfinite(horizon)):
        raise ValueError(f"horizon must be a finite number > 0, got {horizon!r}")


def _run_finite(
    dynamics: ControlAffineDynamics,
    grid: Grid,
    initial: Tensor,
    post: str,
    fields: Sequence[Tensor],
    horizon: float,
    frame_dt: float,
    settings: SolverSettings,
    kind: str,
    progress: bool,
    meta: Mapping[str, Any],
) -> GridValueFunction:
    """Integrate ``horizon`` of time-to-go from ``initial``, storing frames every ``frame_dt``."""
    start = time.perf_counter()
    integ = _integrator(dynamics, grid, settings, post, initial, fields)
    taus = _frame_taus(horizon, frame_dt)
    frames = [initial]
    values = initial
    steps = 0
    bar = _progress(horizon, progress, kind)
    for tau0, tau1 in itertools.pairwise(taus):
        values, n = advance(integ.step, values, tau1 - tau0, integ.max_dt, fields)
        steps += n
        frames.append(values)
        if bar is not None:
            bar.update(tau1 - tau0)
    if bar is not None:
        bar.close()
    stacked = torch.stack(frames[::-1])
    times = -torch.tensor(taus[::-1], dtype=torch.float64)
    info = _meta(meta, kind, settings, integ, start, steps, converged=None, converged_at=None)
    return GridValueFunction(grid, stacked, times, kind, info, settings.torch_dtype, settings.device)


@dataclass
class _Converged:
    values: Tensor
    converged: bool
    converged_at: float | None
    steps: int
    integ: _Integrator
    frozen: Tensor | None
    check_interval: float


ChangeMeasure = Callable[[Tensor, Tensor, Tensor | None], float]
"""``measure(new, old, frozen)``: how much a converged run's result moved over one check interval."""


def sup_change(new: Tensor, old: Tensor, frozen: Tensor | None) -> float:
    """Sup-norm change over the nodes that are not frozen (all nodes when ``frozen`` is None)."""
    change = (new - old).abs()
    if frozen is not None:
        change = change.masked_fill(frozen, 0.0)
    return float(change.max())


def min_change(new: Tensor, old: Tensor, frozen: Tensor | None) -> float:
    """Change of the minimum over the nodes that are not frozen (the R-CLVF offset pass's result)."""
    if frozen is None or not bool(frozen.any()):
        return abs(float(new.min()) - float(old.min()))
    if bool(frozen.all()):
        return 0.0
    return abs(float(new[~frozen].min()) - float(old[~frozen].min()))


def _run_converged(
    dynamics: ControlAffineDynamics,
    grid: Grid,
    initial: Tensor,
    floor: Tensor,
    check_dt: float,
    settings: SolverSettings,
    kind: str,
    progress: bool,
    gamma: float = 0.0,
    freezer: _Freezer | None = None,
    measure: ChangeMeasure = sup_change,
) -> _Converged:
    """Integrate until ``measure`` of the change over a check interval, divided by the interval, is
    below the tolerance (frozen nodes never count).

    The interval is ``check_dt`` but at least ``MIN_CHECK_STEPS`` CFL steps and ``MIN_CHECK_TIME``: a
    bounded step-to-step chatter (ENO stencil switching at inflow edges) must not read as a large rate
    of change.
    """
    integ = _integrator(dynamics, grid, settings, "lower", initial, (floor,), gamma)
    check_dt = max(check_dt, MIN_CHECK_STEPS * integ.max_dt, MIN_CHECK_TIME)
    values = initial
    tau = 0.0
    steps = 0
    converged = False
    frozen = None
    bar = _progress(settings.max_horizon, progress, kind)
    while tau < settings.max_horizon - 1e-12:
        interval = min(check_dt, settings.max_horizon - tau)
        new, n = advance(integ.step, values, interval, integ.max_dt, (floor,), freezer)
        steps += n
        tau += interval
        if freezer is not None:
            frozen = freezer.frozen
        change = measure(new, values, frozen)
        values = new
        if bar is not None:
            bar.update(interval)
        if change / interval < settings.convergence_tol:
            converged = True
            break
    if bar is not None:
        bar.close()
    return _Converged(values, converged, tau if converged else None, steps, integ, frozen, check_dt)


def _meta(
    base: Mapping[str, Any],
    kind: str,
    settings: SolverSettings,
    integ: _Integrator,
    start: float,
    steps: int,
    converged: bool | None,
    converged_at: float | None,
) -> dict[str, Any]:
    return {
        "problem": None,
        **base,
        "kind": kind,
        "scheme": integ.scheme,
        "rk_order": integ.rk_order,
        "dissipation": settings.dissipation,
        "cfl": settings.cfl,
        "dtype": settings.dtype,
        "compiled": integ.compiled,
        "max_dt": integ.max_dt,
        "steps": steps,
        "seconds": time.perf_counter() - start,
        "converged": converged,
        "converged_at": converged_at,
    }


def _as_field(values: Tensor, settings: SolverSettings) -> Tensor:
    return torch.as_tensor(values).to(dtype=settings.torch_dtype, device=settings.device)


def solve_reach_tube(
    dynamics: ControlAffineDynamics,
    grid: Grid,
    target_values: Tensor,
    horizon: float,
    frame_dt: float,
    settings: SolverSettings,
    progress: bool = False,
    meta: Mapping[str, Any] | None = None,
) -> GridValueFunction:
    """Reach tube ``V_r`` of ``{r <= 0}`` on ``[-horizon, 0]``: ``V(., 0) = r``, ``V <- min(V, r)``.

    Args:
        target_values: ``r`` on the grid ``(*shape)``, ``<= 0`` inside the target.
        horizon: ``T > 0``; frames every ``frame_dt`` (the first one shortened to land on ``-T``).
        meta: extra metadata merged into the result's ``meta`` (e.g. ``{"problem": name}``).
    """
    _check_times(horizon, frame_dt)
    _check_inputs(grid, dynamics, {"target_values": target_values})
    r = _as_field(target_values, settings)
    return _run_finite(dynamics, grid, r, "upper", (r,), horizon, frame_dt, settings, "reach", progress, meta or {})


def solve_avoid(
    dynamics: ControlAffineDynamics,
    grid: Grid,
    obstacle_values: Tensor,
    horizon: float,
    frame_dt: float,
    settings: SolverSettings,
    progress: bool = False,
    meta: Mapping[str, Any] | None = None,
) -> GridValueFunction:
    """Finite-horizon avoid value ``V_a`` of ``{c >= 0}``: ``V(., 0) = c``, ``V <- max(V, c)``."""
    _check_times(horizon, frame_dt)
    _check_inputs(grid, dynamics, {"obstacle_values": obstacle_values})
    c = _as_field(obstacle_values, settings)
    return _run_finite(dynamics, grid, c, "lower", (c,), horizon, frame_dt, settings, "avoid", progress, meta or {})


def solve_reach_avoid(
    dynamics: ControlAffineDynamics,
    grid: Grid,
    target_values: Tensor,
    obstacle_values: Tensor,
    horizon: float,
    frame_dt: float,
    settings: SolverSettings,
    progress: bool = False,
    meta: Mapping[str, Any] | None = None,
) -> GridValueFunction:
    """The paper's reach-avoid HJI-VI: terminal ``max(r, c)``, ``V <- max(c, min(r, V))`` after each step."""
    _check_times(horizon, frame_dt)
    _check_inputs(grid, dynamics, {"target_values": target_values, "obstacle_values": obstacle_values})
    r = _as_field(target_values, settings)
    c = _as_field(obstacle_values, settings)
    return _run_finite(
        dynamics,
        grid,
        torch.maximum(r, c),
        "between",
        (r, c),
        horizon,
        frame_dt,
        settings,
        "reach_avoid",
        progress,
        meta or {},
    )


def solve_avoid_forever(
    dynamics: ControlAffineDynamics,
    grid: Grid,
    obstacle_values: Tensor,
    frame_dt: float,
    settings: SolverSettings,
    progress: bool = False,
    meta: Mapping[str, Any] | None = None,
) -> GridValueFunction:
    """Infinite-horizon avoid value: the avoid VI run until converged (``frame_dt`` is the check
    interval; at most ``settings.max_horizon``). One frame at ``t = 0``; ``meta`` says whether and
    when (time-to-go) it converged."""
    _check_times(None, frame_dt)
    _check_inputs(grid, dynamics, {"obstacle_values": obstacle_values})
    start = time.perf_counter()
    c = _as_field(obstacle_values, settings)
    run = _run_converged(dynamics, grid, c, c, frame_dt, settings, "avoid_forever", progress)
    info = _meta(
        {**(meta or {}), "check_interval": run.check_interval},
        "avoid_forever",
        settings,
        run.integ,
        start,
        run.steps,
        run.converged,
        run.converged_at,
    )
    return GridValueFunction(
        grid, run.values.unsqueeze(0), torch.zeros(1), "avoid_forever", info, settings.torch_dtype, settings.device
    )


class _Freezer:
    """R-CLVF divergence handling after each step: nodes that ever reach ``cap`` stay frozen at it
    (the step itself already applied ``V <- max(V, h)``)."""

    def __init__(self, like: Tensor, cap: float) -> None:
        self.cap = cap
        self.frozen = torch.zeros_like(like, dtype=torch.bool)

    def __call__(self, values: Tensor) -> Tensor:
        self.frozen |= values >= self.cap
        return values.masked_fill(self.frozen, self.cap)


OFFSET_MARGIN_CELLS = 2.0
"""Default R-CLVF offset allowance, in grid cells of ``l`` (see :func:`solve_rclvf`)."""


def field_resolution(values: Tensor) -> float:
    """The largest change of a field between neighbouring nodes along any grid dimension: for
    ``l = ||x - p||`` over ``norm_dims`` this is (at most, and nearly) the largest spacing among them."""
    steps = [float(torch.diff(values, dim=d).abs().max()) for d in range(values.ndim) if values.shape[d] > 1]
    return max(steps, default=0.0)


def solve_rclvf(
    dynamics: ControlAffineDynamics,
    grid: Grid,
    distance_values: Tensor,
    gamma: float,
    frame_dt: float,
    settings: SolverSettings,
    offset: float | None = None,
    progress: bool = False,
    meta: Mapping[str, Any] | None = None,
) -> GridValueFunction:
    """The R-CLVF ``V_gamma`` of ``h = l - a`` with ``l = ||x - p||`` (over the chosen dims).

    ``offset=None`` computes ``a`` in two parts:

    * ``a_raw = min V_0``, the minimum over the grid of the ``gamma = 0`` value of ``l`` (0 for a
      stabilizable POI). That pass freezes nodes at ``divergence_cap`` like the R-CLVF pass (outside
      ``|x| > 1`` the cart runs away and its values grow without bound) and is *converged* once the
      minimum over the unfrozen nodes stops moving (:func:`min_change`): elsewhere the ``gamma = 0``
      values may creep on for a long time (nodes approaching the cap from below, extrapolated edges)
      without changing ``a``.
    * ``a = a_raw + offset_margin`` (``settings.offset_margin``; default ``OFFSET_MARGIN_CELLS = 2``
      grid cells of ``l``, see :func:`field_resolution`). With ``a`` exactly ``min V_0`` the robust
      invariant set inside ``{l <= a}`` is marginal: numerical dissipation lifts the values there above
      ``h`` by ``O(dx)``, after which ``+gamma V`` makes them grow until the cap, so ``D_gamma`` comes
      out empty (DI problem 3) or the run never converges (DI problems 1 and 2 with ``a = 0``). Two
      cells of allowance covers that ``O(dx)`` lift on the paper's double integrators and the cart
      and vanishes with the grid spacing.

    Args:
        distance_values: ``l`` on the grid ``(*shape)``.
        gamma: the decay rate ``> 0``.
        offset: ``a`` exactly (no margin added); None computes it as above.

    Returns:
        One frame at ``t = 0``; values at ``settings.divergence_cap`` are outside ``D_gamma``. ``meta``
        holds ``gamma``, ``a``, ``a_raw`` and ``offset_margin`` (None when ``offset`` was given),
        ``divergence_cap``, ``outside_count`` and ``offset_pass`` (how ``a`` was found).
    """
    _check_times(None, frame_dt)
    _check_inputs(grid, dynamics, {"distance_values": distance_values})
    if not (gamma > 0 and math.isfinite(gamma)):
        raise ValueError(f"gamma must be a finite number > 0, got {gamma!r}")
    if offset is not None and not (offset >= 0 and math.isfinite(offset)):
        raise ValueError(f"offset a must be a finite number >= 0 or None, got {offset!r}")
    start = time.perf_counter()
    dist = _as_field(distance_values, settings)
    cap = float(settings.divergence_cap)
    a_raw: float | None = None
    margin: float | None = None
    if offset is None:
        first_freezer = _Freezer(dist, cap)
        first = _run_converged(
            dynamics,
            grid,
            dist,
            dist,
            frame_dt,
            settings,
            "rclvf_offset",
            progress,
            freezer=first_freezer,
            measure=min_change,
        )
        unfrozen = first.values[~first_freezer.frozen]
        a_raw = max(float(unfrozen.min()) if unfrozen.numel() else cap, 0.0)
        margin = settings.offset_margin
        if margin is None:
            margin = OFFSET_MARGIN_CELLS * field_resolution(dist)
        a = a_raw + float(margin)
        if not first.converged:
            warnings.warn(
                f"R-CLVF offset pass (gamma = 0) did not converge within max_horizon {settings.max_horizon}: "
                f"a_raw = {a_raw:.4g} is the minimum reached (numerical dissipation on closed orbits, e.g. the "
                "Dubins car on a coarse grid, keeps lifting it); consider a finer grid or problem.rclvf_offset",
                stacklevel=2,
            )
        offset_pass = {
            "computed": True,
            "converged": first.converged,
            "converged_at": first.converged_at,
            "outside_count": int(first_freezer.frozen.sum()),
            "seconds": time.perf_counter() - start,
        }
    else:
        a = float(offset)
        offset_pass = {"computed": False}
    h = dist - a
    freezer = _Freezer(h, cap)
    run = _run_converged(dynamics, grid, h, h, frame_dt, settings, "rclvf", progress, gamma, freezer)
    outside = int(freezer.frozen.sum())
    if outside == h.numel():
        warnings.warn(
            f"R-CLVF: every node reached divergence_cap {cap} (D_gamma empty on this grid with a = {a:.4g}); "
            "the grid may be too coarse to hold a robust invariant set in {l <= a}: refine it or raise the offset",
            stacklevel=2,
        )
    extra = {
        "gamma": float(gamma),
        "a": a,
        "a_raw": a_raw,
        "offset_margin": margin,
        "divergence_cap": cap,
        "outside_count": outside,
        "offset_pass": offset_pass,
        "check_interval": run.check_interval,
    }
    info = _meta(
        {**(meta or {}), **extra}, "rclvf", settings, run.integ, start, run.steps, run.converged, run.converged_at
    )
    return GridValueFunction(
        grid, run.values.unsqueeze(0), torch.zeros(1), "rclvf", info, settings.torch_dtype, settings.device
    )


# ---- problems ---------------------------------------------------------------------------------


def _set_values(problem: Problem, label: str, states: Tensor) -> tuple[Tensor, Tensor]:
    """``(function, inside)`` for a problem set: a target's ``r`` or an obstacle's ``c``, and the
    ``<= 0``-inside field used by the edge warning."""
    kind, _, index = label.partition("_")
    if kind == "reach":
        r = problem.targets[int(index) - 1].target_function(states)
        return r, r
    obstacle = problem.forever_obstacle if label == "avoid_forever" else problem.obstacles[int(index) - 1]
    c = obstacle.obstacle_function(states)
    return c, -c


def solve_value(problem: Problem, name: str, settings: SolverSettings, progress: bool = False) -> GridValueFunction:
    """Solve one of ``problem.value_names()`` (``reach_i``, ``avoid_j``, ``avoid_forever``, ``rclvf``)
    or ``reach_avoid`` (target 1 against the forever obstacle, else obstacle 1, over target 1's horizon)."""
    names = [*problem.value_names(), "reach_avoid"]
    if name not in names:
        raise ValueError(f"unknown value {name!r} for problem {problem.name!r}; expected one of {names}")
    grid, dyn = problem.grid, problem.dynamics
    states = grid.states(dtype=settings.torch_dtype, device=settings.device)
    meta = {"problem": problem.name, "name": name}
    if name.startswith("reach_") and name != "reach_avoid":
        r, inside = _set_values(problem, name, states)
        warn_if_touches_edge(inside, grid, f"{problem.name} target {name.split('_')[1]}")
        i = int(name.split("_")[1])
        return solve_reach_tube(dyn, grid, r, problem.reach_horizon(i), problem.frame_dt, settings, progress, meta)
    if name.startswith("avoid_") and name != "avoid_forever":
        c, inside = _set_values(problem, name, states)
        warn_if_touches_edge(inside, grid, f"{problem.name} obstacle {name.split('_')[1]}")
        j = int(name.split("_")[1])
        return solve_avoid(dyn, grid, c, problem.avoid_horizon(j), problem.frame_dt, settings, progress, meta)
    if name == "avoid_forever":
        c, inside = _set_values(problem, name, states)
        warn_if_touches_edge(inside, grid, f"{problem.name} forever obstacle")
        return solve_avoid_forever(dyn, grid, c, problem.frame_dt, settings, progress, meta)
    if name == "rclvf":
        dist = problem.poi_distance(states)
        return solve_rclvf(
            dyn, grid, dist, problem.gamma, problem.frame_dt, settings, problem.rclvf_offset, progress, meta
        )
    if problem.forever_obstacle is not None:
        c_label = "avoid_forever"
    elif problem.num_obstacles:
        c_label = "avoid_1"
    else:
        raise ValueError(f"problem {problem.name!r} has no obstacle for a reach-avoid value")
    r, r_inside = _set_values(problem, "reach_1", states)
    c, c_inside = _set_values(problem, c_label, states)
    warn_if_touches_edge(r_inside, grid, f"{problem.name} target 1")
    warn_if_touches_edge(c_inside, grid, f"{problem.name} {c_label.replace('_', ' ')} obstacle")
    return solve_reach_avoid(dyn, grid, r, c, problem.reach_horizon(1), problem.frame_dt, settings, progress, meta)


def compute_problem_values(
    problem: Problem, settings: SolverSettings, reach_avoid: bool = False, progress: bool = False
) -> dict[str, GridValueFunction]:
    """Every value Algorithm 1 needs, in ``problem.value_names()`` order (``reach_avoid`` last if asked)."""
    names = problem.value_names() + (["reach_avoid"] if reach_avoid else [])
    return {name: solve_value(problem, name, settings, progress) for name in names}
