"""The held-step margin is a bound: over one held step, under any disturbance signal, a grid value never
rises by more than its first-order prediction plus ``delta * kappa``, and never moves by more than ``w_sup``;
and it is small where the value is semiconcave (a supergradient's prediction is nearly right there).

Checked by brute force: random states, held controls and piecewise-constant disturbance signals
(switching 16 times within the step, box corners and interior points), integrated independently of
the propagation code (the double integrator exactly; the Dubins car with 256 RK4 sub-steps).
"""

from __future__ import annotations

import pytest
import torch

from neural_ras.acs import HeldStepBound
from neural_ras.acs.held_step_fields import shift, window_max
from neural_ras.grid.settings import SolverSettings
from neural_ras.ground_truth import solve_value
from neural_ras.problem import load_problem

PIECES = 16


def _di_step(x: torch.Tensor, u: torch.Tensor, d: torch.Tensor, delta: float) -> torch.Tensor:
    """Exact double-integrator step ``x1' = x2 + d``, ``x2' = u`` with ``u`` held and ``d`` piecewise
    constant on ``PIECES`` equal pieces: ``d`` is ``(PIECES, N)``."""
    h = delta / PIECES
    x1, x2 = x[:, 0].clone(), x[:, 1].clone()
    for k in range(PIECES):
        x1 = x1 + (x2 + d[k]) * h + 0.5 * u * h * h
        x2 = x2 + u * h
    return torch.stack([x1, x2], -1)


def _dubins_step(x: torch.Tensor, u: torch.Tensor, d: torch.Tensor, delta: float) -> torch.Tensor:
    """The Dubins car ``(cos x3 + d1, sin x3 + d2, u)`` over the step with 256 RK4 sub-steps; ``d`` is
    ``(PIECES, N, 2)``, each piece held over ``16`` sub-steps."""
    sub = 16
    h = delta / (PIECES * sub)

    def rate(z: torch.Tensor, dk: torch.Tensor) -> torch.Tensor:
        return torch.stack([torch.cos(z[:, 2]) + dk[:, 0], torch.sin(z[:, 2]) + dk[:, 1], u], -1)

    for k in range(PIECES):
        for _ in range(sub):
            k1 = rate(x, d[k])
            k2 = rate(x + 0.5 * h * k1, d[k])
            k3 = rate(x + 0.5 * h * k2, d[k])
            k4 = rate(x + h * k3, d[k])
            x = x + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


def _signals(gen: torch.Generator, n: int, k: int, bound: float, kind: str) -> torch.Tensor:
    """``(PIECES, n, k)`` disturbance signals in ``[-bound, bound]^k``: random corners or uniform."""
    draws = torch.rand(PIECES, n, k, generator=gen, dtype=torch.float64)
    if kind == "corners":
        draws = (draws > 0.5).to(torch.float64)
    return bound * (2 * draws - 1)


def _first_order(problem, grad: torch.Tensor, rate: torch.Tensor, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
    """``phi = dV/dt + g . (f + G_u u) + max_d g . G_d d`` at the step's start (the half-space's rate)."""
    dyn = problem.dynamics
    v = dyn.drift(x) + (dyn.control_matrix(x) * u[:, None, None]).sum(-1)
    e = (grad.unsqueeze(-1) * dyn.disturbance_matrix(x)).sum(-2)
    dlo, dhi = dyn.box("disturbance", x)
    return rate + (grad * v).sum(-1) + torch.maximum(e * dlo, e * dhi).sum(-1)


@pytest.mark.parametrize(
    ("name", "overrides", "box", "delta", "step"),
    [
        ("paper_di3", {"shape": [41, 41]}, (-1.6, 1.6), 0.05, _di_step),
        ("paper_dubins_pi", {"shape": [25, 25, 17]}, (-4.0, 4.0), 0.1, _dubins_step),
    ],
)
def test_no_disturbance_signal_beats_the_held_step_bound(name, overrides, box, delta, step):
    problem = load_problem(name, overrides)
    value = solve_value(problem, "reach_2", SolverSettings(accuracy="medium"))
    bound = HeldStepBound(value, problem.dynamics, delta)
    gen = torch.Generator().manual_seed(0)
    n, dim = 3000, problem.dynamics.state_dim
    x = box[0] + (box[1] - box[0]) * torch.rand(n, dim, generator=gen, dtype=torch.float64)
    if dim == 3:
        x[:, 2] = -3.1 + 6.2 * torch.rand(n, generator=gen, dtype=torch.float64)
    t = -0.5 * value.horizon
    v0, grad, rate = value.evaluate(x, t)
    variation = bound.variation(x, t)
    kappa = variation.kappa(grad)
    u_max = problem.dynamics.control_hi[0]
    d_max = problem.dynamics.disturbance_hi[0]
    k = problem.dynamics.disturbance_dim
    beaten_first_order = 0
    for trial, kind in enumerate(["corners", "uniform", "corners", "uniform"]):
        u = u_max * (2 * torch.rand(n, generator=gen, dtype=torch.float64) - 1)
        if trial == 0:
            u = torch.where(grad[:, -1] > 0, -u_max, u_max) * torch.ones_like(u)  # the value-optimal control
        d = _signals(gen, n, k, d_max, kind)
        end = step(x, u, d if k > 1 else d[..., 0], delta)
        v1 = value.value(end, t + delta)
        phi = _first_order(problem, grad, rate, x, u)
        ok = torch.isfinite(v1) & torch.isfinite(v0)
        rise = (v1 - v0)[ok]
        assert bool((rise <= delta * (phi + kappa)[ok] + 1e-9).all()), float((rise - delta * (phi + kappa)[ok]).max())
        assert bool(((v1 - v0).abs()[ok] <= variation.w_sup[ok] + 1e-9).all())
        beaten_first_order += int((rise > delta * phi[ok] + 1e-9).sum())
    assert beaten_first_order > 0, "the first-order prediction alone is never beaten: the check has no teeth"
    assert bool((kappa[torch.isfinite(kappa)] >= 0).all())


def test_the_window_covers_a_held_step():
    """The pooled window reaches as far as a held step can move (speed bound times delta) plus the
    interpolation cell, in every dimension (the heading of the Dubins car turns by up to pi * delta)."""
    problem = load_problem("paper_dubins_pi", {"shape": [25, 25, 17]})
    value = solve_value(problem, "reach_2", SolverSettings(accuracy="low"))
    delta = 0.1
    bound = HeldStepBound(value, problem.dynamics, delta)
    reach = [1.2 * delta, 1.2 * delta, problem.dynamics.control_hi[0] * delta]
    for d, h in enumerate(problem.grid.spacings):
        assert bound.widths[d] * h >= reach[d] + h - 1e-12


@pytest.mark.parametrize("periodic", [False, True])
@pytest.mark.parametrize("shape", [(7,), (5, 9), (3, 4, 6)])
def test_window_max_and_shift_equal_a_gathered_brute_force(shape, periodic):
    """The pooling's doubling windows and the sliced shifts against gathering every offset's nodes."""
    x = torch.rand(*shape, generator=torch.Generator().manual_seed(len(shape)), dtype=torch.float64)

    def moved(dim: int, offset: int) -> torch.Tensor:
        index = torch.arange(shape[dim]) + offset
        return x.index_select(dim, index % shape[dim] if periodic else index.clamp(0, shape[dim] - 1))

    for dim in range(len(shape)):
        for step in (1, -1):
            assert torch.equal(shift(x, dim, step, periodic), moved(dim, step))
        for width in range(6):
            expected = torch.stack([moved(dim, o) for o in range(-width, width + 1)]).amax(0)
            assert torch.equal(window_max(x, dim, width, periodic), expected), (dim, width)
