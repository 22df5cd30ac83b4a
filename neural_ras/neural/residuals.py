"""HJI variational-inequality residuals, one pure function per value kind, in time-to-go form.

Networks are trained on ``V(x, tau)`` with time-to-go ``tau = -t >= 0`` (value time ``t <= 0``), so
``dV/dtau = -dV/dt``. ``H(x, p) = min_u max_d p . (f + G_u u + G_d d)`` is the shared dynamics'
Hamiltonian (controller minimises, disturbance maximises). Each VI below is the grid solver's,
rewritten with ``dV/dtau``; a residual is 0 exactly where the VI holds:

* reach (``V_r = inf_u min_s r``, ``V_r <= r``): ``0 = min{r - V, H - V_tau}``, residual
  ``max(V_tau - H, V - r)``;
* avoid, finite or forever (``V_a = inf_u max_s c``, ``V_a >= c``): ``0 = max{c - V, H - V_tau}``,
  residual ``min(V_tau - H, V - c)``;
* reach-avoid (robust mode's ``finish``, ``V = inf_u min_s max(r(x(s)), max_{s' <= s} c(x(s')))``):
  ``0 = max{c - V, min{r - V, H - V_tau}}``, residual ``min(V - c, max(V_tau - H, V - r))``;
* in the target *at the deadline* (robust mode's ``chain_i``, no ``min`` with ``r`` along the way):
  ``0 = max{c - V, H - V_tau}``, residual ``min(V_tau - H, V - c)`` (``V_tau - H`` without an obstacle),
  with ``V(x, 0) = max(r, c)``;
* R-CLVF (``V = inf_u max_s e^{gamma s} h``, ``V >= h``, ``h = ||x - p|| - a``):
  ``0 = max{h - V, H + gamma V - V_tau}``, residual ``min(V_tau - H - gamma V, V - h)``.

Why the R-CLVF is trained time-dependent: the stationary VI ``0 = max{h - V, H + gamma V}`` does not
pin its solution down (for the 1D cart every ``C (1 - |x|)^(-gamma)`` with ``C >= K`` solves it away
from the inner region), so a network can settle on a wrong zero-loss function. The time-dependent
VI above with ``V(x, 0) = h`` has a unique solution that grows with ``tau`` to the R-CLVF; the
network learns it on ``tau in [0, T]`` with ``T`` past convergence and is evaluated at ``tau = T``.
The same holds for avoid-forever (``V = const >= max c`` also solves its stationary VI).

Divergence outside ``D_gamma``: there ``V(x, tau)`` grows like ``e^{gamma tau}`` without bound. We
represent it by the cap ``C`` (the grid's ``divergence_cap``): the network learns
``min(V, C)``, the solution of ``0 = min{C - V, max{h - V, H + gamma V - V_tau}}``, i.e. residual
``max(V - C, min(V_tau - H - gamma V, V - h))``. Values at or above ``C`` read as outside
``D_gamma``; ``C`` must exceed ``max h`` over the domain so the terminal condition is below it.

Shapes: every tensor argument is ``(N,)`` (values, ``dV/dtau``, ``H``, terminal function) and the
result is ``(N,)``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import Tensor

from neural_ras.neural.terminals import ChainedTerminal
from neural_ras.problem import Problem
from neural_ras.value import CHAINED_FAMILIES, STATIONARY_KINDS

NEURAL_KINDS: tuple[str, ...] = ("reach", "avoid", "avoid_forever", "rclvf", "reach_avoid")


def reach_residual(values: Tensor, dvdtau: Tensor, ham: Tensor, target: Tensor) -> Tensor:
    """Reach tube (min with ``r``): ``max(V_tau - H, V - r)``."""
    return torch.maximum(dvdtau - ham, values - target)


def avoid_residual(values: Tensor, dvdtau: Tensor, ham: Tensor, obstacle: Tensor) -> Tensor:
    """Avoid tube (max with ``c``), finite horizon or forever: ``min(V_tau - H, V - c)``."""
    return torch.minimum(dvdtau - ham, values - obstacle)


def reach_avoid_residual(values: Tensor, dvdtau: Tensor, ham: Tensor, target: Tensor, obstacle: Tensor) -> Tensor:
    """Reach-avoid tube (``max`` with ``c`` of the ``min`` with ``r``): ``min(V - c, max(V_tau - H, V - r))``."""
    return torch.minimum(values - obstacle, reach_residual(values, dvdtau, ham, target))


def rclvf_residual(
    values: Tensor, dvdtau: Tensor, ham: Tensor, h: Tensor, gamma: float, cap: float | None = None
) -> Tensor:
    """R-CLVF: ``min(V_tau - H - gamma V, V - h)``, and ``max(V - cap, .)`` with a divergence cap.

    With ``dvdtau = 0`` this is the residual of the stationary R-CLVF-VI (paper eq. CLVF-VI).
    """
    res = torch.minimum(dvdtau - ham - gamma * values, values - h)
    if cap is not None:
        res = torch.maximum(values - cap, res)
    return res


@dataclass(frozen=True)
class ValueSpec:
    """Which VI a network solves.

    Attributes:
        name: the problem's value name (``reach_1``, ``avoid_1``, ``avoid_forever``, ``rclvf``; robust
            mode's ``chain_i`` and ``finish``).
        kind: one of :data:`NEURAL_KINDS` (a robust value's is :meth:`~neural_ras.problem.Problem.value_kind`'s:
            ``reach_avoid``, or ``reach`` on a problem with neither a forever obstacle nor a grid edge).
        horizon: ``T``; the network lives on ``tau in [0, T]``. For the stationary kinds
            (avoid_forever, rclvf) ``T`` is a training horizon past convergence and the value is
            read at ``tau = T``.
        terminal: ``l(x)``, ``(..., n) -> (...)``: ``r_i``, ``c_j``, ``c`` or ``h``; ``V(x, 0) = l(x)``.
        gamma: R-CLVF decay rate (0 for the other kinds).
        offset: R-CLVF ``a`` in ``h = ||x - p|| - a`` (0 for the other kinds).
        cap: R-CLVF divergence cap (None: uncapped).
        chained: the :class:`~neural_ras.neural.terminals.ChainedTerminal` of a robust value
            (its ``terminal``; None for the paper's values).
        at_deadline: the value asks for the target at the deadline only (``chain_i``), not a tube.
    """

    name: str
    kind: str
    horizon: float
    terminal: Callable[[Tensor], Tensor]
    gamma: float = 0.0
    offset: float = 0.0
    cap: float | None = None
    chained: ChainedTerminal | None = None
    at_deadline: bool = False

    @property
    def stationary(self) -> bool:
        """Whether the value is read once converged (``tau = T``) and has ``dV/dt = 0``."""
        return self.kind in STATIONARY_KINDS


def value_spec(
    problem: Problem,
    name: str,
    *,
    horizon: float | None = None,
    rclvf_offset: float | None = None,
    divergence_cap: float | None = None,
    chained: ChainedTerminal | None = None,
) -> ValueSpec:
    """The :class:`ValueSpec` of value ``name`` of ``problem``.

    Args:
        horizon: required (``> 0``) for avoid_forever and rclvf; for reach/avoid it must be None or
            the window's length.
        rclvf_offset: ``a``; default the problem's ``rclvf_offset`` (required for rclvf when that is None).
        divergence_cap: R-CLVF cap, ``> max h`` over the problem's domain; None for none.
        chained: a robust value's terminal (:func:`make_chained_terminal`); required for ``chain_i`` and
            ``finish``, refused for the others.
    """
    parsed = problem.check_value_name(name)
    if horizon is not None and not horizon > 0:
        raise ValueError(f"horizon must be > 0, got {horizon}")
    kind = parsed.family
    if parsed.chained != (chained is not None):
        raise ValueError(f"{name}: a chained terminal is {'required' if chained is None else 'refused'} "
                         f"(it belongs to robust mode's {list(CHAINED_FAMILIES)} values)")
    if chained is not None:
        start, deadline = problem.value_window(parsed)
        if horizon is not None and abs(horizon - (deadline - start)) > 1e-12:
            raise ValueError(f"{name} has the problem's horizon {deadline - start}; got value_settings.horizon="
                             f"{horizon} (leave it null)")
        return ValueSpec(name, problem.value_kind(parsed), deadline - start, chained, chained=chained,
                         at_deadline=kind == "chain")
    if kind in ("reach", "avoid"):
        window = problem.reach_horizon(parsed.index) if kind == "reach" else problem.avoid_horizon(parsed.index)
        if horizon is not None and abs(horizon - window) > 1e-12:
            raise ValueError(
                f"{name} has the problem's horizon {window}; got value_settings.horizon={horizon} (leave it null)"
            )
        s = (problem.targets if kind == "reach" else problem.obstacles)[parsed.index - 1]
        terminal = s.target_function if kind == "reach" else s.obstacle_function
        return ValueSpec(name, kind, window, terminal)
    if horizon is None:
        raise ValueError(
            f"{name} is a converged (stationary) value: set a training horizon > 0 (value_settings.horizon)"
        )
    if kind == "avoid_forever":
        return ValueSpec(name, kind, float(horizon), problem.forever_obstacle.obstacle_function)
    offset = problem.rclvf_offset if rclvf_offset is None else float(rclvf_offset)
    if offset is None or offset < 0:
        raise ValueError(
            f"rclvf needs the offset a >= 0 of h = ||x - p|| - a: problem {problem.name!r} leaves it to be computed; "
            f"set value_settings.rclvf_offset (or take it from a grid reference), got {offset}"
        )

    def h(states: Tensor) -> Tensor:
        return problem.poi_distance(states) - offset

    if divergence_cap is not None:
        h_max = float(h(problem.grid.states(torch.float64)).max())
        if not divergence_cap > h_max:
            raise ValueError(f"divergence_cap {divergence_cap} must exceed max h = {h_max:.4g} over the domain")
    return ValueSpec(name, kind, float(horizon), h, gamma=problem.gamma, offset=float(offset), cap=divergence_cap)


def level_of_interest(problem: Problem, spec: ValueSpec) -> float:
    """The level whose sublevel set the value decides, known before any value is: 0 (the zero level of reach,
    avoid and chained values; an R-CLVF's SRCIS boundary when there is no forever obstacle) or, for an R-CLVF
    with a forever obstacle, the smallest ``h = ||x - p|| - a`` over the obstacle's nodes of the problem grid.

    Where the obstacle, not the domain edge, binds ``I_M`` (its level is then the smallest value over the
    obstacle), the latter bounds the ``I_M`` level from below (``V >= h``) and equals it where ``V = h`` at
    the obstacle's node nearest the POI (``paper_di3``: ``0.5 - a``; ``paper_dubins_pi``: the box corner,
    ``1.58 - a``); it moves with the offset ``a``. The domain edge is left out: it is not where the set is
    decided.
    """
    if spec.kind != "rclvf" or problem.forever_obstacle is None:
        return 0.0
    nodes = problem.grid.states(torch.float64).reshape(-1, problem.grid.ndim)
    inside = problem.forever_obstacle.obstacle_function(nodes) >= 0
    if not bool(inside.any()):
        return 0.0
    return float(spec.terminal(nodes[inside]).min())


def hji_residual(spec: ValueSpec, dynamics, states: Tensor, values: Tensor, dvdx: Tensor, dvdtau: Tensor) -> Tensor:
    """The residual of ``spec``'s VI at ``states (N, n)`` given ``V``, ``dV/dx (N, n)``, ``dV/dtau (N,)``."""
    ham = dynamics.hamiltonian(states, dvdx)
    if spec.chained is not None:
        return _chained_residual(spec, spec.chained, states, values, dvdtau, ham)
    terminal = spec.terminal(states)
    if spec.kind == "reach":
        return reach_residual(values, dvdtau, ham, terminal)
    if spec.kind in ("avoid", "avoid_forever"):
        return avoid_residual(values, dvdtau, ham, terminal)
    return rclvf_residual(values, dvdtau, ham, terminal, spec.gamma, spec.cap)


def _chained_residual(
    spec: ValueSpec, chained: ChainedTerminal, states: Tensor, values: Tensor, dvdtau: Tensor, ham: Tensor
) -> Tensor:
    """The residual of a robust value: a reach(-avoid) tube (``finish``) or the target at the deadline (``chain_i``)."""
    obstacle = chained.obstacle(states)
    if spec.at_deadline:
        return dvdtau - ham if obstacle is None else avoid_residual(values, dvdtau, ham, obstacle)
    target = chained.target(states)
    if obstacle is None:
        return reach_residual(values, dvdtau, ham, target)
    return reach_avoid_residual(values, dvdtau, ham, target, obstacle)


def make_chained_terminal(problem: Problem, name: str, field: Tensor | None, im_level: float | None) -> ChainedTerminal:
    """The :class:`ChainedTerminal` of robust value ``name`` (``chain_i``: own target ``r_i``; ``finish``:
    none) from its target field on ``problem.grid`` (:func:`neural_ras.chaining.target_field`; None: a
    placeholder a checkpoint fills)."""
    parsed = problem.check_value_name(name)
    if not parsed.chained:
        raise ValueError(f"{name} is not a chained value (expected chain_<i> or finish)")
    own = problem.targets[parsed.index - 1].target_function if parsed.family == "chain" else None
    return ChainedTerminal(problem.grid, field, own, problem.robust_obstacle_function, im_level)
