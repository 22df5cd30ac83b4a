"""HJI-VI residuals vanish on the 1D cart's closed forms (docs/architecture.md) and not on perturbed ones.

Closed forms for ``x' = x + u``, ``|u| <= 1``, ``z = |x|``, in time-to-go ``tau = -t``:
* reach ``{z <= rho}``: ``V = max(1 - (1 - z) e^tau, 0) - rho`` for ``z < 1``, ``z - rho`` otherwise;
* avoid ``c = z - 1``: ``V = z - 1`` for ``z <= 1``, ``(z - 1) e^tau`` otherwise;
* time-dependent R-CLVF ``V = max_{s <= tau} e^{gamma s} z(s)`` along ``z(s) = 1 - (1 - z) e^s``: ``z`` on
  the inner part, ``K (1 - z)^-gamma`` once converged (``tau >= s*``), ``e^{gamma tau} (1 - (1 - z) e^tau)``
  before, ``e^{gamma tau} (1 + (z - 1) e^tau)`` for ``z >= 1``; the stationary R-CLVF is its limit.
"""

from __future__ import annotations

import math

import pytest
import torch

from neural_ras.dynamics import make_dynamics
from neural_ras.neural.residuals import (
    avoid_residual,
    hji_residual,
    rclvf_residual,
    reach_residual,
    value_spec,
)
from neural_ras.problem import load_problem

CART = make_dynamics("cart1d")
GAMMA = 0.5
RHO = 0.5


def cart_reach(x: torch.Tensor, tau: torch.Tensor, rho: float = RHO) -> torch.Tensor:
    z = x.abs().squeeze(-1)
    return torch.where(z < 1, torch.clamp(1 - (1 - z) * torch.exp(tau), min=0) - rho, z - rho)


def cart_avoid(x: torch.Tensor, tau: torch.Tensor) -> torch.Tensor:
    z = x.abs().squeeze(-1)
    return torch.where(z <= 1, z - 1, (z - 1) * torch.exp(tau))


def cart_rclvf(x: torch.Tensor, tau: torch.Tensor | None = None, gamma: float = GAMMA) -> torch.Tensor:
    """Time-dependent R-CLVF; ``tau=None`` gives the converged (stationary) one (inf for ``z >= 1``)."""
    z = x.abs().squeeze(-1)
    k = (gamma / (1 + gamma)) ** gamma / (1 + gamma)
    converged = k * (1 - z).clamp_min(1e-300) ** (-gamma)
    if tau is None:
        return torch.where(z <= 1 / (1 + gamma), z, torch.where(z < 1, converged, torch.full_like(z, math.inf)))
    s_star = torch.log(gamma / ((1 + gamma) * (1 - z).clamp_min(1e-300)))
    before = torch.exp(gamma * tau) * (1 - (1 - z) * torch.exp(tau))
    outside = torch.exp(gamma * tau) * (1 + (z - 1) * torch.exp(tau))
    inner = torch.where(s_star <= tau, converged, before)
    return torch.where(z >= 1, outside, torch.where(z <= 1 / (1 + gamma), z, inner))


def _derivatives(fn, x: torch.Tensor, tau: torch.Tensor):
    x = x.clone().requires_grad_(True)
    tau = tau.clone().requires_grad_(True)
    v = fn(x, tau)
    dvdx, dvdtau = torch.autograd.grad(v.sum(), (x, tau))
    return v.detach(), dvdx, dvdtau


def _samples(n: int = 2000, z_max: float = 1.9, tau_max: float = 3.0, avoid: tuple[float, ...] = ()):
    gen = torch.Generator().manual_seed(1)
    x = (2 * torch.rand(n, 1, generator=gen, dtype=torch.float64) - 1) * z_max
    keep = torch.ones(n, dtype=torch.bool)
    for kink in avoid:
        keep &= (x.abs().squeeze(-1) - kink).abs() > 1e-3
    tau = tau_max * torch.rand(n, generator=gen, dtype=torch.float64)
    return x[keep], tau[keep]


@pytest.fixture(scope="module")
def cart():
    return load_problem("cart1d")


def test_reach_residual_vanishes_on_closed_form(cart):
    x, tau = _samples(avoid=(1.0,))
    tau = tau / 3.0
    v, dvdx, dvdtau = _derivatives(cart_reach, x, tau)
    spec = value_spec(cart, "reach_1")
    res = hji_residual(spec, CART, x, v, dvdx, dvdtau)
    assert res.abs().max() < 1e-12
    perturbed = hji_residual(spec, CART, x, v + 0.05 * torch.sin(3 * x.squeeze(-1)), dvdx, dvdtau)
    assert perturbed.abs().mean() > 1e-2


def test_avoid_residual_vanishes_on_closed_form():
    x, tau = _samples(avoid=(1.0,))
    v, dvdx, dvdtau = _derivatives(cart_avoid, x, tau)
    obstacle = x.abs().squeeze(-1) - 1
    res = avoid_residual(v, dvdtau, CART.hamiltonian(x, dvdx), obstacle)
    assert res.abs().max() < 1e-12
    slower = avoid_residual(v, 0.5 * dvdtau, CART.hamiltonian(x, dvdx), obstacle)
    assert slower[x.abs().squeeze(-1) > 1.05].abs().min() > 1e-3


@pytest.mark.parametrize("gamma", [0.3, 0.5, 1.0])
def test_rclvf_residual_vanishes_time_dependent(gamma):
    x, tau = _samples(avoid=(1.0, 1 / (1 + gamma)))
    v, dvdx, dvdtau = _derivatives(lambda a, b: cart_rclvf(a, b, gamma), x, tau)
    h = x.abs().squeeze(-1)
    res = rclvf_residual(v, dvdtau, CART.hamiltonian(x, dvdx), h, gamma)
    assert res.abs().max() < 1e-9 * max(1.0, float(v.abs().max()))
    wrong_gamma = rclvf_residual(v, dvdtau, CART.hamiltonian(x, dvdx), h, gamma + 0.2)
    assert wrong_gamma.abs().mean() > 1e-2


def _space_gradient(fn, x: torch.Tensor):
    x = x.clone().requires_grad_(True)
    v = fn(x)
    return v.detach(), torch.autograd.grad(v.sum(), x)[0]


def test_rclvf_stationary_residual_and_its_non_uniqueness():
    """The stationary VI holds on the R-CLVF and also on ``C (1 - z)^-gamma`` with ``C > K`` away from the
    inner part: the reason the network is trained on the time-dependent VI."""
    x, _ = _samples(z_max=0.99, avoid=(1 / (1 + GAMMA),))
    zero = torch.zeros(len(x), dtype=torch.float64)
    h = x.abs().squeeze(-1)
    v, dvdx = _space_gradient(lambda a: cart_rclvf(a, None), x)
    res = rclvf_residual(v, zero, CART.hamiltonian(x, dvdx), h, GAMMA)
    assert res.abs().max() < 1e-9 * float(v.abs().max())
    outer = h > 0.9
    fake, dfake = _space_gradient(lambda a: 2.0 * (1 - a.abs().squeeze(-1)) ** (-GAMMA), x[outer])
    fake_res = rclvf_residual(fake, zero[outer], CART.hamiltonian(x[outer], dfake), h[outer], GAMMA)
    assert fake_res.abs().max() < 1e-9 * float(fake.max())
    assert (fake - v[outer]).abs().min() > 0.5


def test_rclvf_cap_is_a_zero_residual_plateau():
    """``min(V, cap)`` solves the capped VI: on the plateau (``grad V = 0``, ``V_tau = 0``) the residual is 0."""
    values = torch.full((5,), 3.0, dtype=torch.float64)
    zeros = torch.zeros(5, dtype=torch.float64)
    h = torch.linspace(0.5, 2.0, 5, dtype=torch.float64)
    assert rclvf_residual(values, zeros, zeros, h, GAMMA, cap=3.0).abs().max() == 0
    assert rclvf_residual(values, zeros, zeros, h, GAMMA).abs().min() > 1.0


def test_reach_residual_sign_convention():
    """Inside the tube, decreasing faster than the Hamiltonian allows is a positive residual."""
    values = torch.tensor([0.0])
    assert reach_residual(values, torch.tensor([-2.0]), torch.tensor([-1.0]), torch.tensor([1.0])) == -1.0
    assert reach_residual(values, torch.tensor([0.0]), torch.tensor([-1.0]), torch.tensor([1.0])) == 1.0


def test_value_spec_errors(cart):
    with pytest.raises(ValueError, match="unknown value 'reach_3' for problem 'cart1d'"):
        value_spec(cart, "reach_3")
    with pytest.raises(ValueError, match="horizon must be > 0"):
        value_spec(cart, "rclvf", horizon=-1.0, rclvf_offset=0.0)
    with pytest.raises(ValueError, match="training horizon"):
        value_spec(cart, "rclvf", rclvf_offset=0.0)
    with pytest.raises(ValueError, match="offset a"):
        value_spec(cart, "rclvf", horizon=2.0)
    with pytest.raises(ValueError, match="leave it null"):
        value_spec(cart, "reach_1", horizon=2.0)
    with pytest.raises(ValueError, match="divergence_cap"):
        value_spec(cart, "rclvf", horizon=2.0, rclvf_offset=0.0, divergence_cap=1.0)
    spec = value_spec(cart, "rclvf", horizon=2.0, rclvf_offset=0.0, divergence_cap=3.0)
    assert spec.stationary and spec.gamma == cart.gamma and spec.cap == 3.0
