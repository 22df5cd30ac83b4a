"""Admissible control sets: closed forms (1D cart), brute force over controls, band logic, sampling."""

import math

import pytest
import torch
from analytic_values import CartAvoid, CartRCLVF, CartReach

from neural_ras.acs import (
    ACSSettings,
    contains,
    dynamics_terms,
    intersect,
    sample,
    stabilize_halfspace,
    step_change_bound,
    value_halfspace,
)
from neural_ras.dynamics import Cart1D, DoubleIntegrator, SingleIntegrator

DT = torch.float64


class Quadratic:
    """Synthetic value ``V = (x - c)^T P (x - c) + s t - level`` (any kind), for brute-force tests."""

    def __init__(self, kind, center, p, slope, level, horizon=1.0):
        self.kind, self.horizon, self.meta = kind, horizon, {"divergence_cap": 1e6}
        self.c = torch.tensor(center, dtype=DT)
        self.p = torch.tensor(p, dtype=DT)
        self.slope, self.level = slope, level

    def value(self, states, t):
        y = states - self.c
        return ((y @ self.p) * y).sum(-1) + self.slope * t - self.level

    def gradients(self, states, t):
        y = states - self.c
        return y @ (self.p + self.p.T), torch.full((states.shape[0],), self.slope, dtype=DT)

    def evaluate(self, states, t):
        return self.value(states, t), *self.gradients(states, t)


@pytest.mark.parametrize(
    ("gamma", "hat_gamma"),
    [(0.3, 0.0), (0.3, 0.3), (0.5, 0.3)],
)
def test_cart_stabilize_acs_matches_closed_form(gamma, hat_gamma):
    """docs/architecture.md, "Closed forms" (paper Fig. 1): u < -(1 + hg) x inner, u < -x - (hg/g)(1 - x) outer."""
    dyn = Cart1D()
    settings = ACSSettings(strict_margin=1e-9)
    x = torch.linspace(0.01, 0.99, 197, dtype=DT).unsqueeze(-1)
    x = x[(x[:, 0] - 1 / (1 + gamma)).abs() > 1e-3]
    hs = stabilize_halfspace("rclvf", dyn, CartRCLVF(gamma), x, hat_gamma=hat_gamma, settings=settings)
    aset = intersect([hs], *dyn.box("control", x), settings)
    z = x[:, 0]
    inner = z <= 1 / (1 + gamma)
    bound = torch.where(inner, -(1 + hat_gamma) * z, -z - (hat_gamma / gamma) * (1 - z))
    feasible = bound - 1e-9 >= -1.0
    assert torch.equal(~aset.empty, feasible)
    if hat_gamma == gamma:
        assert bool(aset.empty[~inner].all()), "hat_gamma = gamma: empty in the outer part"
    else:
        assert not bool(aset.empty.any())
    upper = aset.vertices[:, 1, 0][feasible]
    assert torch.allclose(upper, torch.clamp(bound[feasible] - 1e-9, max=1.0), atol=1e-8)
    assert torch.allclose(aset.vertices[:, 0, 0][feasible], torch.full_like(upper, -1.0))
    mirrored = stabilize_halfspace("rclvf", dyn, CartRCLVF(gamma), -x, hat_gamma=hat_gamma, settings=settings)
    mset = intersect([mirrored], *dyn.box("control", x), settings)
    assert torch.equal(mset.empty, aset.empty)
    assert torch.allclose(mset.vertices[:, 0, 0][feasible], -upper, atol=1e-8)


def test_stabilize_acs_empty_outside_domain():
    dyn = Cart1D()
    x = torch.tensor([[1.0], [-1.5], [0.2]], dtype=DT)
    hs = stabilize_halfspace("rclvf", dyn, CartRCLVF(0.5), x, hat_gamma=0.3, settings=ACSSettings())
    assert hs.empty.tolist() == [True, True, False]


def _brute_feasible(halfspaces, grid_u, slack=0.0):
    """(N, G) whether each control of a dense sweep satisfies every active half-space (with slack)."""
    ok = torch.ones(halfspaces[0].b.shape[0], grid_u.shape[0], dtype=torch.bool)
    for hs in halfspaces:
        lhs = hs.a @ grid_u.T
        ok &= ~hs.empty.unsqueeze(-1) & (~hs.active.unsqueeze(-1) | (lhs <= hs.b.unsqueeze(-1) - slack))
    return ok


def _check_against_brute(dyn, halfspaces, grid_u, settings):
    lo, hi = dyn.box("control", grid_u)
    aset = intersect(halfspaces, lo, hi, settings)
    brute = _brute_feasible(halfspaces, grid_u)
    robust = _brute_feasible(halfspaces, grid_u, slack=1e-6).any(-1)
    assert bool((~aset.empty)[robust].all()), "the ACS misses controls a dense sweep finds"
    assert bool((~brute.any(-1) & ~aset.empty).sum() <= 0.02 * aset.empty.numel()), "thin sets only"
    for policy in ("uniform", "center", "value_optimal"):
        uniforms = torch.rand(aset.valid.shape, dtype=DT)
        u = sample(aset, policy, uniforms, halfspaces[0].a)
        ok = contains(halfspaces, u, lo, hi)
        assert bool(ok[~aset.empty].all()), f"{policy} sampled a control outside the ACS"
        if policy == "value_optimal":
            score = (halfspaces[0].a @ grid_u.T).masked_fill(~brute, math.inf).min(-1).values
            mine = (halfspaces[0].a * u).sum(-1)
            has = brute.any(-1) & ~aset.empty
            assert bool((mine[has] <= score[has] + 1e-9).all()), "value_optimal is not the ACS minimiser"
    return aset


def test_scalar_acs_against_brute_force_cart():
    dyn = Cart1D()
    settings = ACSSettings()
    x = (torch.rand(400, 1, dtype=DT) * 2.4 - 1.2).clamp(-1.19, 1.19)
    grid_u = torch.linspace(-1, 1, 4001, dtype=DT).unsqueeze(-1)
    for t in (-0.7, -0.2):
        hs = [
            value_halfspace("reach", dyn, CartReach(0.5, 1.0), x, t=t, delta=0.05, settings=settings),
            value_halfspace("avoid", dyn, CartAvoid(1.0), x, t=t, delta=0.05, settings=settings),
            value_halfspace("forever", dyn, CartAvoid(math.inf), x, t=0.0, delta=0.05, settings=settings),
        ]
        _check_against_brute(dyn, hs, grid_u, settings)
    stab = stabilize_halfspace("rclvf", dyn, CartRCLVF(0.5), x, hat_gamma=0.3, settings=settings)
    _check_against_brute(dyn, [stab], grid_u, settings)


def test_scalar_acs_against_brute_force_double_integrator_with_disturbance():
    dyn = DoubleIntegrator(disturbance_bound=0.2)
    settings = ACSSettings(band_lower=40.0, band_upper=40.0)
    x = torch.rand(500, 2, dtype=DT) * 4 - 2
    grid_u = torch.linspace(-1, 1, 4001, dtype=DT).unsqueeze(-1)
    values = [
        Quadratic("reach", [0.0, 0.0], [[1.0, 0.3], [0.3, 0.5]], 0.4, 1.0),
        Quadratic("avoid_forever", [0.0, 1.0], [[-1.0, 0.0], [0.0, -1.0]], 0.0, -0.25),
    ]
    hs = [value_halfspace(f"v{i}", dyn, v, x, t=-0.3, delta=0.05, settings=settings) for i, v in enumerate(values)]
    assert bool(hs[0].active.any()) and bool(hs[1].active.any())
    _check_against_brute(dyn, hs, grid_u, settings)
    grad, _ = values[0].gradients(x, -0.3)
    d_star = torch.where(grad[:, :1] > 0, 0.2, -0.2).to(DT)
    assert torch.allclose(hs[0].worst_disturbance, d_star), "b uses the value's own worst disturbance"


def test_vector_acs_against_brute_force():
    dyn = SingleIntegrator(dim=2)
    settings = ACSSettings(band_lower=100.0, band_upper=100.0, level_margin=0.0)
    torch.manual_seed(1)
    x = torch.rand(300, 2, dtype=DT) * 2 - 1
    axis = torch.linspace(-1, 1, 201, dtype=DT)
    grid_u = torch.stack(torch.meshgrid(axis, axis, indexing="ij"), -1).reshape(-1, 2)
    values = [
        Quadratic("reach", [0.2, -0.1], [[1.0, 0.0], [0.0, 2.0]], 0.8, 0.3),
        Quadratic("avoid", [-0.5, 0.5], [[-1.0, 0.2], [0.2, -1.0]], 0.5, -0.2),
        Quadratic("avoid_forever", [0.6, 0.6], [[-0.5, 0.0], [0.0, -0.5]], 0.0, -0.1),
    ]
    hs = [value_halfspace(f"v{i}", dyn, v, x, t=-0.4, delta=0.1, settings=settings) for i, v in enumerate(values)]
    aset = _check_against_brute(dyn, hs, grid_u, settings)
    assert 0 < int(aset.empty.sum()) < x.shape[0], "the test should cover empty and non-empty sets"


def test_band_logic_and_step_bound():
    dyn = Cart1D()
    settings = ACSSettings(band_lower=1.0, band_upper=0.1, level_margin=0.0)
    vf = CartAvoid(math.inf)
    x = torch.tensor([[0.5], [0.97], [0.999], [1.0005]], dtype=DT)
    delta = 0.02
    hs = value_halfspace("forever", dyn, vf, x, t=0.0, delta=delta, settings=settings)
    grad, grad_t = vf.gradients(x, 0.0)
    w = step_change_bound(dynamics_terms(dyn, x), grad, grad_t, delta)
    assert torch.allclose(w[:3], delta * (x[:3, 0].abs() + 1.0))
    values = vf.value(x, 0.0)
    assert torch.equal(hs.active, (values >= -w) & (values <= 0.1 * w) & ~hs.empty)
    assert hs.active.tolist() == [False, True, True, False]
    assert hs.empty.tolist() == [False, False, False, True]
    paper = value_halfspace("forever", dyn, vf, x, t=0.0, delta=delta, settings=ACSSettings(halfspace="paper",
        closed_tol=0.0))
    assert torch.allclose(paper.b[1], -x[1, 0]), "paper form: b = -dV/dx f"
    assert torch.allclose(hs.b[1] - settings.closed_tol, -x[1, 0] - values[1] / delta)


def test_uniform_sampling_covers_interval():
    dyn = Cart1D()
    x = torch.full((20000, 1), 0.6, dtype=DT)
    hs = stabilize_halfspace("rclvf", dyn, CartRCLVF(0.5), x, hat_gamma=0.0, settings=ACSSettings())
    aset = intersect([hs], *dyn.box("control", x))
    u = sample(aset, "uniform", torch.rand(aset.valid.shape, dtype=DT))[:, 0]
    lower, upper = -1.0, -0.6
    assert float(u.min()) >= lower and float(u.max()) < upper
    assert abs(float(u.mean()) - 0.5 * (lower + upper)) < 0.01
    assert float(u.min()) < lower + 0.01 and float(u.max()) > upper - 0.01
    centre = sample(aset, "center", torch.rand(aset.valid.shape, dtype=DT))[:, 0]
    assert torch.allclose(centre, torch.full_like(centre, 0.5 * (lower + upper)))


def test_bad_settings_and_inputs():
    with pytest.raises(ValueError, match="band_lower"):
        ACSSettings(band_lower=-1)
    with pytest.raises(ValueError, match="halfspace"):
        ACSSettings(halfspace="loose")
    with pytest.raises(ValueError, match="vertex_tol must be a finite number > 0"):
        ACSSettings(vertex_tol=float("nan"))
    dyn = Cart1D()
    x = torch.zeros(3, 1, dtype=DT)
    with pytest.raises(ValueError, match="kind"):
        value_halfspace("r", dyn, CartRCLVF(0.5), x, t=0.0, delta=0.01, settings=ACSSettings())
    with pytest.raises(ValueError, match="rclvf"):
        stabilize_halfspace("r", dyn, CartReach(0.5, 1.0), x, hat_gamma=0.1, settings=ACSSettings())
    hs = stabilize_halfspace("rclvf", dyn, CartRCLVF(0.5), x, hat_gamma=0.1, settings=ACSSettings())
    aset = intersect([hs], *dyn.box("control", x))
    with pytest.raises(ValueError, match="unknown sampling"):
        sample(aset, "random", torch.rand(3, 2))
    with pytest.raises(ValueError, match="at least one"):
        intersect([], *dyn.box("control", x))
