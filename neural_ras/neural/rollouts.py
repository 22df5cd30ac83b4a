"""Upper bounds of a reach-tube value from closed-loop rollouts, for supervision by a one-sided hinge.

For the reach value ``V(x, t) = inf_u min_{s in [t, 0]} r(xi(s))`` (value time ``t <= 0``, time-to-go
``tau = -t``) any admissible control signal started at ``x`` with ``tau`` to go gives
``V(x, -tau) <= min_{s <= tau} r(x(s))``. :func:`reach_upper_bounds` rolls out the HJ-optimal control of
the current network (``u = argmin_u dV/dx . G_u u``, held over each step of length ``dt``, RK4), from
``R`` start states with ``tau_0`` to go; every point ``x_k`` of a rollout (``tau_0 - k dt`` to go) gets
the bound ``B_k = min_{j >= k} [r(x_j) + c (s_j - s_k)]``, suffix minima over the rest of its own path.

Disturbance: the value is robust (``inf_u sup_d``), and a rollout with one disturbance bounds nothing. The
realised controls form an open-loop signal, though, and where the disturbance enters additively through a
constant ``G_d`` into state dims that neither ``f`` nor ``G_u`` depend on (the double integrator's
``x1``, the Dubins car's position), every disturbance moves the path by at most
``c s`` with ``c = || |G_d| d_max ||_2`` from the undisturbed one; ``r``, a signed distance, is
1-Lipschitz, so ``sup_d min_s r <= min_s [r(x_s) + c s]``. :func:`disturbance_drift_rate` checks that
structure and returns ``c`` (0 without a disturbance); other disturbed systems are refused.

The bounds hold for the exact trajectories of the held controls; RK4's error (0 for the double
integrator) and the bound's sampling at the step times are the only approximations, both tiny against a
network's error. Shapes: states ``(N, n)``, tau and bounds ``(N,)``.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor

from neural_ras.neural.derivatives import terminal_with_gradient, value_with_input_derivatives
from neural_ras.neural.siren import ValueNetwork


def disturbance_drift_rate(dynamics, lo: Tensor, hi: Tensor, probes: int = 256) -> float:
    """``c``, the fastest a disturbance can move a path away from the undisturbed one under the same open-loop
    control, for dynamics whose disturbance is additive, constant and decoupled (checked at ``probes`` random
    states of the box ``[lo, hi]``); 0 without a disturbance. Raises ValueError for any other disturbance."""
    if dynamics.disturbance_dim == 0:
        return 0.0
    gen = torch.Generator().manual_seed(0)
    states = lo + (hi - lo) * torch.rand(probes, lo.shape[0], generator=gen, dtype=lo.dtype)
    g_d = dynamics.disturbance_matrix(states)
    moved = g_d.abs().sum(dim=(0, 2)) > 0
    shifted = states.clone()
    shifted[:, moved] = lo[moved] + (hi - lo)[moved] * torch.rand(probes, int(moved.sum()), generator=gen,
                                                                  dtype=lo.dtype)
    others = lo + (hi - lo) * torch.rand(probes, lo.shape[0], generator=gen, dtype=lo.dtype)
    decoupled = (
        torch.allclose(g_d, dynamics.disturbance_matrix(others))
        and torch.allclose(dynamics.drift(states), dynamics.drift(shifted))
        and torch.allclose(dynamics.control_matrix(states), dynamics.control_matrix(shifted))
    )
    if not decoupled:
        raise ValueError(
            "rollout bounds of a disturbed value need a constant, additive disturbance into states that the drift "
            "and the control matrix do not depend on (as in the double integrator and the Dubins car)"
        )
    d_lo, d_hi = dynamics.box("disturbance", lo)
    magnitude = torch.maximum(d_lo.abs(), d_hi.abs())
    return float(torch.linalg.vector_norm(g_d[0].abs() @ magnitude))


def reach_upper_bounds(
    net: ValueNetwork,
    dynamics,
    target: Callable[[Tensor], Tensor],
    starts: Tensor,
    tau0: float,
    *,
    dt: float,
    drift_rate: float = 0.0,
) -> tuple[Tensor, Tensor, Tensor]:
    """Roll out the network's HJ-optimal control from ``starts (R, n)`` with ``tau0 > 0`` to go, in
    ``K = ceil(tau0 / dt)`` held steps of ``tau0 / K``; returns every visited point and its bound:
    ``states (R (K + 1), n)``, ``tau (R (K + 1),)`` (``tau0 - k tau0 / K``) and ``bounds`` (``>= V`` there),
    ordered step by step (the ``R`` starts first). ``target`` is ``r``; ``drift_rate`` is
    :func:`disturbance_drift_rate`'s ``c``. No gradients flow (the bounds are data)."""
    if not tau0 > 0 or not dt > 0:
        raise ValueError(f"rollouts need tau0 > 0 and dt > 0, got tau0={tau0}, dt={dt}")
    steps = max(1, int(-(-tau0 // dt)))
    h = tau0 / steps
    x = starts.detach()
    path, taus = [x], [torch.full_like(x[:, 0], tau0)]
    with torch.no_grad():
        for k in range(steps):
            tau = taus[-1]
            terminal = terminal_with_gradient(target, x)
            _, dvdx, _ = value_with_input_derivatives(net, x, tau, *terminal, "reverse")
            x = dynamics.rk4_step(x, dynamics.optimal_control(x, dvdx), None, h)
            path.append(x)
            taus.append(torch.full_like(tau, max(0.0, tau0 - (k + 1) * h)))
        bounds = [target(path[-1])]
        for point in reversed(path[:-1]):
            bounds.append(torch.minimum(target(point), bounds[-1] + drift_rate * h))
    return torch.cat(path), torch.cat(taus), torch.cat(bounds[::-1])
