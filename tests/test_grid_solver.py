"""The grid solver against closed forms (docs/architecture.md, "Closed forms"), convergence orders, periodic dims,
problem-level API, compiled == eager, and settings validation."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from torch import Tensor

from neural_ras.domain import Grid
from neural_ras.dynamics import Cart1D, ControlAffineDynamics, SingleIntegrator
from neural_ras.grid.rclvf import solve_rclvf
from neural_ras.grid.runs import MIN_CHECK_STEPS, MIN_CHECK_TIME
from neural_ras.grid.settings import SolverSettings
from neural_ras.grid.solver import solve_avoid, solve_avoid_forever, solve_reach_avoid, solve_reach_tube
from neural_ras.ground_truth import compute_problem_values, solve_value
from neural_ras.problem import load_problem
from neural_ras.propagation.modes import PaperMode
from neural_ras.runtime import Runtime

CART = Cart1D(control_bound=1.0)
CART_GRID = Grid((-2.0,), (2.0,), (201,))
Z = CART_GRID.axis(0).abs()
DEFAULTS = SolverSettings()
EAGER = {"settings": DEFAULTS, "runtime": Runtime(compile=False)}
"""The default settings, solved eagerly."""


def _away(z: Tensor, kinks: list[float], margin: float) -> Tensor:
    mask = torch.ones_like(z, dtype=torch.bool)
    for k in kinks:
        mask &= (z - k).abs() > margin
    return mask


# ---- 1D cart closed forms -------------------------------------------------------------------


def test_cart_reach_tube_matches_the_closed_form_at_every_frame():
    rho = 0.5
    vf = solve_reach_tube(CART, CART_GRID, Z - rho, horizon=1.0, frame_dt=0.1, **EAGER)
    assert vf.kind == "reach" and vf.horizon == pytest.approx(1.0)
    assert torch.allclose(vf.times, torch.linspace(-1.0, 0.0, 11, dtype=torch.float64))
    for k, t in enumerate(vf.times.tolist()):
        big_t = -t
        exact = torch.where(Z < 1, (1 - (1 - Z) * math.exp(big_t)).clamp(min=0), Z) - rho
        mask = _away(Z, [0.0, 1 - math.exp(-big_t), 1.0], 0.08)
        assert float((vf.values[k] - exact).abs()[mask].max()) < 5e-4, t
    zero_level = 1 - rho * math.exp(-1.0)  # the reach set's edge at t = -1
    states = torch.tensor([[zero_level - 0.02], [zero_level + 0.02]], dtype=torch.float64)
    v = vf.value(states, -1.0)
    assert v[0] < 0 < v[1]


def _zero_interval(vf, t: float) -> tuple[float, float]:
    inside = CART_GRID.axis(0)[vf.value(CART_GRID.states(torch.float64), t) <= 0]
    return float(inside.min()), float(inside.max())


def test_cart_reach_at_the_deadline_is_the_closed_form_and_drops_the_states_that_cannot_stay():
    """Target ``[1.2, 1.4]``, beyond ``|x| = 1`` where the cart cannot stand still. From ``x`` the points
    reachable at ``tau`` fill ``[(x - 1) e^tau + 1, (x + 1) e^tau - 1]``, so the state can be in the target at the
    deadline iff ``2.2 e^-tau - 1 <= x <= 0.4 e^-tau + 1``; the tube also keeps the rest of the target, where
    the state is now and must leave."""
    tau, h = 0.5, CART_GRID.spacings[0]
    r = (CART_GRID.axis(0) - 1.3).abs() - 0.1
    tube = solve_reach_tube(CART, CART_GRID, r, horizon=tau, frame_dt=0.1, **EAGER)
    deadline = solve_reach_tube(CART, CART_GRID, r, horizon=tau, frame_dt=0.1, **EAGER, at_deadline=True)
    far = -5.0 * torch.ones_like(r)
    deadline_ra = solve_reach_avoid(CART, CART_GRID, r, far, horizon=tau, frame_dt=0.1, **EAGER,
                                    at_deadline=True)
    assert torch.allclose(deadline.values, deadline_ra.values, atol=1e-12)
    assert bool((deadline.values >= tube.values - 1e-5).all())  # up to the WENO scheme's non-monotone round-off
    lo, hi = _zero_interval(deadline, -tau)
    assert abs(lo - (2.2 * math.exp(-tau) - 1)) <= 2 * h and abs(hi - (0.4 * math.exp(-tau) + 1)) <= 2 * h
    tube_lo, tube_hi = _zero_interval(tube, -tau)
    assert abs(tube_lo - lo) <= 2 * h and tube_hi == pytest.approx(1.4)


def test_cart_avoid_matches_the_closed_form():
    vf = solve_avoid(CART, CART_GRID, Z - 1.0, horizon=1.0, frame_dt=0.25, **EAGER)
    exact = torch.where(Z <= 1, Z - 1, (Z - 1) * math.e)
    mask = _away(Z, [0.0, 1.0], 0.08)
    assert float((vf.values[0] - exact).abs()[mask].max()) < 5e-4
    assert bool((vf.values >= (Z - 1.0) - 1e-12).all())  # V_a >= c by construction


def _cart_rclvf_exact(z: Tensor, gamma: float, a: float) -> Tensor:
    """docs/architecture.md, "Closed forms" with ``h = z - a``: ``V = h`` for ``z <= z* = (1 + gamma a) / (1 + gamma)``,
    ``K (1 - z)^-gamma`` with ``K = (z* - a) (1 - z*)^gamma`` beyond (``a = 0``: the section's ``K``)."""
    z_star = (1 + gamma * a) / (1 + gamma)
    k = (z_star - a) * (1 - z_star) ** gamma
    return torch.where(z_star >= z, z - a, k * (1 - z).clamp(min=1e-12) ** (-gamma))


@pytest.mark.parametrize("gamma", [0.5, 0.2])
def test_cart_rclvf_matches_the_closed_form(gamma):
    settings = SolverSettings(convergence_tol=1e-3, divergence_cap=20.0)
    vf = solve_rclvf(CART, CART_GRID, Z, gamma=gamma, frame_dt=0.05, settings=settings, offset=0.0)
    meta = vf.meta
    assert meta["converged"] and meta["a"] == 0.0 and meta["gamma"] == gamma and meta["divergence_cap"] == 20.0
    assert meta["a_raw"] is None and meta["offset_margin"] is None  # a given: used exactly
    k = (gamma / (1 + gamma)) ** gamma / (1 + gamma)
    exact = torch.where(1 / (1 + gamma) >= Z, Z, k * (1 - Z).clamp(min=1e-12) ** (-gamma))
    assert torch.allclose(exact, _cart_rclvf_exact(Z, gamma, 0.0))
    mask = _away(Z, [0.0, 1 / (1 + gamma)], 0.1) & (Z < 0.8)
    assert float((vf.values[0] - exact).abs()[mask].max()) < 1.5e-3
    outside = vf.values[0] >= 20.0
    assert meta["outside_count"] == int(outside.sum())
    assert bool(outside[Z >= 1.15].all()) and not bool(outside[Z < 0.95].any())  # D_gamma = {|x| < 1}


def test_cart_rclvf_with_the_computed_offset_matches_the_closed_form():
    """The offset pass (gamma = 0, capped like the R-CLVF: the values beyond ``|x| = 1`` run away) finds
    ``a_raw ~ 0``; the R-CLVF of ``h = z - a`` with ``a = a_raw + 2 dx`` matches its closed form."""
    gamma = 0.5
    settings = SolverSettings(convergence_tol=1e-3, divergence_cap=20.0)
    vf = solve_rclvf(CART, CART_GRID, Z, gamma=gamma, frame_dt=0.05, settings=settings)
    meta, dx = vf.meta, CART_GRID.spacings[0]
    assert meta["offset_pass"]["computed"] and meta["offset_pass"]["converged"] and meta["converged"]
    assert 0.0 <= meta["a_raw"] < dx  # exactly 0 in the continuum; O(dx) from dissipation
    assert meta["offset_margin"] == pytest.approx(2 * dx) and meta["a"] == pytest.approx(meta["a_raw"] + 2 * dx)
    exact = _cart_rclvf_exact(Z, gamma, meta["a"])
    mask = _away(Z, [0.0, (1 + gamma * meta["a"]) / (1 + gamma)], 0.1) & (Z < 0.8)
    assert float((vf.values[0] - exact).abs()[mask].max()) < 1.5e-3
    outside = vf.values[0] >= 20.0
    assert bool(outside[Z >= 1.15].all()) and not bool(outside[Z < 0.95].any())


def test_rclvf_offset_of_a_stabilizable_poi_is_about_zero():
    grid = Grid((-2.0,), (2.0,), (81,))
    z = grid.axis(0).abs()
    settings = SolverSettings(
        convergence_tol=1e-3, divergence_cap=10.0, dissipation="local", offset_margin=0.01
    )
    vf = solve_rclvf(CART, grid, z, gamma=0.5, frame_dt=0.05, settings=settings)
    assert vf.meta["offset_pass"]["computed"] and vf.meta["offset_pass"]["converged"]
    assert 0.0 <= vf.meta["a_raw"] < grid.spacings[0]
    assert vf.meta["offset_margin"] == 0.01 and vf.meta["a"] == pytest.approx(vf.meta["a_raw"] + 0.01)


def test_di3_rclvf_with_the_computed_offset_converges_on_a_region_around_the_poi():
    """Problem 3's POI is not an equilibrium (``a > 0``). With ``a`` exactly ``min V_0`` the invariant set
    in ``{||x|| <= a}`` is marginal (on 101^2 dissipation pushes every value to the cap); with the default
    two-cell allowance the R-CLVF converges, finite on a ball around the POI, with the POI in the SRCIS."""
    problem = load_problem("paper_di3", {"shape": [61, 61]})
    states = problem.grid.states(dtype=torch.float64)
    dist = problem.poi_distance(states)
    settings = SolverSettings(accuracy="medium", max_horizon=40.0)
    vf = solve_rclvf(problem.dynamics, problem.grid, dist, gamma=problem.gamma, frame_dt=problem.frame_dt,
        settings=settings)
    meta, dx = vf.meta, max(problem.grid.spacings)
    assert meta["offset_pass"]["converged"] and meta["converged"]
    assert 0.15 < meta["a_raw"] < 0.4 and meta["a"] == pytest.approx(meta["a_raw"] + 2 * dx)
    finite = vf.values[0] < settings.divergence_cap
    assert bool(finite[dist <= 1.0].all())
    assert vf.value(torch.zeros(1, 2, dtype=torch.float64), 0.0).item() <= 0.0


# ---- single integrator: closed form and convergence orders ----------------------------------


def test_single_integrator_interval_reach_closed_form():
    """The closed form: ``V = max(|x| - T, 0) - rho``. On the linear part ``|x| > T`` the information
    comes from outside the kinks and the error is tiny; inside, the V-shaped minimum of ``r`` at 0 is eroded
    by the scheme (a known O(dx) effect at kinked minima, here ~0.1 dx)."""
    grid = Grid((-2.0,), (2.0,), (81,))
    x = grid.axis(0)
    vf = solve_reach_tube(SingleIntegrator(1), grid, x.abs() - 0.5, horizon=0.5, frame_dt=0.5, **EAGER)
    error = (vf.values[0] - ((x.abs() - 0.5).clamp(min=0) - 0.5)).abs()
    assert float(error[x.abs() >= 0.74].max()) < 5e-5
    assert float(error.max()) < 0.5 * grid.spacings[0]
    # WENO is not monotone: near the kinked minimum it undershoots min r = -0.5 by ~0.1 dx (first order: exact)
    assert float(vf.values.min()) > -0.5 - 0.15 * grid.spacings[0]
    low = solve_reach_tube(SingleIntegrator(1), grid, x.abs() - 0.5, horizon=0.5, frame_dt=0.5,
        settings=SolverSettings("low"))
    assert float(low.values.min()) >= -0.5 - 1e-12


@pytest.mark.parametrize(("accuracy", "min_order"), [("low", 0.95), ("medium", 1.8), ("high", 2.8), ("very_high", 3.3)])
def test_single_integrator_reach_converges_at_the_scheme_order(accuracy, min_order):
    """``V = sqrt(1 + max(|x| - T, 0)^2) - 1`` for ``r = sqrt(1 + x^2) - 1``; errors are measured away from
    the kink ``|x| = T`` and from the boundary's domain of influence. WENO5 + TVD-RK3 at fixed CFL is
    limited by the third-order time error (measured fits: 1.03, 3.3, 3.7, 3.9)."""
    dyn = SingleIntegrator(1)
    horizon = 0.5
    errors, spacings = [], []
    for n in (61, 121, 241, 481):
        grid = Grid((-3.0,), (3.0,), (n,))
        x = grid.axis(0)
        vf = solve_reach_tube(
            dyn, grid, torch.sqrt(1 + x**2) - 1, horizon=horizon, frame_dt=horizon,
            settings=SolverSettings(accuracy)
        )
        exact = torch.sqrt(1 + (x.abs() - horizon).clamp(min=0) ** 2) - 1
        mask = (x.abs() >= 0.8) & (x.abs() <= 1.8)
        errors.append(float((vf.values[0] - exact).abs()[mask].max()))
        spacings.append(grid.spacings[0])
    order = np.polyfit(np.log(spacings), np.log(errors), 1)[0]
    assert order >= min_order, (accuracy, errors, order)


# ---- periodic dimension ---------------------------------------------------------------------


class Rotor(ControlAffineDynamics):
    """``theta' = 1`` on a circle (a control input that does nothing): ``V_tau = V_theta``."""

    def __init__(self) -> None:
        super().__init__(1, [-1.0], [1.0], periodic_dims=[0])

    def drift(self, states: Tensor) -> Tensor:
        return torch.ones_like(states)

    def control_matrix(self, states: Tensor) -> Tensor:
        return states.new_zeros(*states.shape, 1)


def test_periodic_transport_reach_wraps_around():
    """``r = sin(theta)``, horizon ``T``: ``V = min_{s in [0, T]} sin(theta + s)`` (the interval wraps past pi)."""
    grid = Grid((-math.pi,), (math.pi,), (256,), periodic_dims=(0,))
    theta = grid.axis(0)
    horizon = 2.0
    vf = solve_reach_tube(Rotor(), grid, torch.sin(theta), horizon=horizon, frame_dt=horizon,
        settings=SolverSettings())
    start, end = theta, theta + horizon
    contains_min = torch.remainder(1.5 * math.pi - start, 2 * math.pi) <= horizon
    exact = torch.where(contains_min, torch.full_like(theta, -1.0), torch.minimum(torch.sin(start), torch.sin(end)))
    # kinks: where the minimum switches between the endpoints, and where 3 pi / 2 enters the window
    switch = torch.remainder(theta - (0.5 * math.pi - 1.0), math.pi).clamp(max=math.pi)
    smooth = (
        (torch.minimum(switch, math.pi - switch) > 0.15)
        & (torch.remainder(1.5 * math.pi - start + 0.15, 2 * math.pi) > 0.3)
        & (torch.remainder(1.5 * math.pi - start - horizon + 0.15, 2 * math.pi) > 0.3)
    )
    assert float((vf.values[0] - exact).abs()[smooth].max()) < 2e-3


# ---- reach-avoid, avoid forever, problems -----------------------------------------------------


def test_reach_avoid_equals_reach_when_the_obstacle_is_far_and_respects_the_obstacle():
    r = Z - 0.5
    far = -torch.ones_like(Z) * 5.0
    reach = solve_reach_tube(CART, CART_GRID, r, horizon=0.5, frame_dt=0.1, **EAGER)
    ra = solve_reach_avoid(CART, CART_GRID, r, far, horizon=0.5, frame_dt=0.1, **EAGER)
    assert torch.allclose(reach.values, ra.values, atol=1e-12)
    c = 0.1 - (Z - 0.9).abs()  # an obstacle shell around |x| = 0.9
    blocked = solve_reach_avoid(CART, CART_GRID, r, c, horizon=0.5, frame_dt=0.1, **EAGER)
    assert bool((blocked.values >= c - 1e-12).all()) and bool((blocked.values >= reach.values - 1e-5).all())
    assert blocked.kind == "reach_avoid"


def test_avoid_forever_reports_convergence():
    dyn = SingleIntegrator(1)
    grid = Grid((-2.0,), (2.0,), (81,))
    x = grid.axis(0)
    vf = solve_avoid_forever(dyn, grid, 0.5 - x.abs(), frame_dt=0.1, **EAGER)
    interval = vf.meta["check_interval"]
    assert interval == pytest.approx(max(MIN_CHECK_STEPS * 0.75 * 0.05, MIN_CHECK_TIME))  # more than frame_dt
    assert vf.meta["converged"] is True and vf.meta["converged_at"] == pytest.approx(interval)
    assert vf.horizon == math.inf and vf.values.shape == (1, 81)
    diverging = solve_avoid_forever(CART, CART_GRID, Z - 1.0, frame_dt=0.1,
        settings=SolverSettings(max_horizon=0.5))
    assert diverging.meta["converged"] is False and diverging.meta["converged_at"] is None


def test_problem_values_come_in_order_with_their_metadata():
    problem = load_problem("paper_di1", {"shape": [31, 31]})
    settings = SolverSettings(accuracy="medium", convergence_tol=1e-2, max_horizon=10.0)
    values = compute_problem_values(problem, settings, reach_avoid=True)
    assert list(values) == [*PaperMode(problem).value_names(), "reach_avoid"]
    for name, vf in values.items():
        for key in ("problem", "kind", "scheme", "rk_order", "dissipation", "cfl", "seconds", "converged"):
            assert key in vf.meta, (name, key)
        assert vf.meta["problem"] == "paper_di1" and vf.meta["scheme"] == "eno2" and vf.meta["rk_order"] == 2
    assert values["reach_1"].horizon == pytest.approx(1.0) and values["reach_1"].values.shape[0] == 101
    assert values["avoid_forever"].meta["converged"] is True
    rclvf = values["rclvf"].meta
    assert {"gamma", "a", "divergence_cap", "outside_count"} <= set(rclvf) and rclvf["gamma"] == 0.2
    inside = torch.tensor([[0.0, 0.0]], dtype=torch.float64)
    assert values["reach_1"].value(inside, -1.0).item() == pytest.approx(-0.5, abs=1e-9)  # r(0) = -0.5 is min r
    # the POI is an equilibrium of problem 1, so V_gamma(poi) = h(poi) = -a; V >= h holds on the grid too, and
    # dissipation at the minimum of h lifts V there by at most two cells (measured: 1.3 cells here)
    v_poi, dx = values["rclvf"].value(inside, 0.0).item(), max(problem.grid.spacings)
    assert -rclvf["a"] - 1e-9 <= v_poi <= -rclvf["a"] + 2 * dx
    with pytest.raises(ValueError, match="unknown value 'reach_2'"):
        solve_value(problem, "reach_2", settings)


def test_frames_land_on_a_horizon_that_is_not_a_multiple_of_frame_dt():
    vf = solve_reach_tube(CART, CART_GRID, Z - 0.5, horizon=0.25, frame_dt=0.1, **EAGER)
    assert vf.times.tolist() == pytest.approx([-0.25, -0.2, -0.1, 0.0])


# ---- compiled path, settings ----------------------------------------------------------------


def test_compiled_stages_equal_eager_stages():
    compiled = solve_reach_tube(CART, CART_GRID, Z - 0.5, horizon=0.2, frame_dt=0.1,
        settings=DEFAULTS, runtime=Runtime(compile=True))
    if not compiled.meta["compiled"]:
        pytest.skip("torch.compile is unavailable here (the solver fell back to eager stages)")
    eager = solve_reach_tube(CART, CART_GRID, Z - 0.5, horizon=0.2, frame_dt=0.1, **EAGER)
    assert torch.equal(compiled.values, eager.values)  # the same IEEE operations in the same order


def test_settings_presets_overrides_and_validation():
    assert (SolverSettings("low").resolved_scheme, SolverSettings("low").resolved_rk_order) == ("upwind1", 1)
    s = SolverSettings(accuracy="high", scheme="weno5", dtype="float32")
    assert (s.resolved_scheme, s.resolved_rk_order, s.torch_dtype) == ("weno5", 3, torch.float32)
    assert SolverSettings(dtype=torch.float32).dtype == "float32"
    bad = [
        ({"accuracy": "ultra"}, "unknown accuracy 'ultra'"),
        ({"scheme": "weno7"}, "unknown spatial scheme 'weno7'"),
        ({"rk_order": 4}, "rk_order must be one of"),
        ({"dissipation": "none"}, "unknown dissipation 'none'"),
        ({"cfl": 1.5}, r"cfl must be a number in \(0, 1\]"),
        ({"cfl": True}, r"cfl must be a number in \(0, 1\]"),
        ({"dtype": "float16"}, "unknown dtype 'float16'"),
        ({"convergence_tol": 0.0}, "convergence_tol must be a finite number > 0"),
        ({"max_horizon": "10"}, "max_horizon must be a finite number > 0, got '10'"),
        ({"offset_margin": -0.1}, "offset_margin must be a finite number >= 0 or None"),
        ({"offset_margin": "0.1"}, "offset_margin must be a finite number >= 0 or None"),
        ({"device": "gpu0"}, "device 'gpu0' is not a torch device"),
    ]
    for cfg, message in bad:
        with pytest.raises(ValueError, match=message):
            SolverSettings(**cfg)
    with pytest.raises(TypeError, match="compile"):  # how a solve runs is a Runtime's (neural_ras.runtime)
        SolverSettings(compile=False)
    with pytest.raises(ValueError, match=r"runtime.compile must be true, false or 'auto', got 'maybe'"):
        Runtime(compile="maybe")


def test_bad_solver_inputs_are_rejected_before_work():
    with pytest.raises(ValueError, match="horizon must be a finite number > 0"):
        solve_reach_tube(CART, CART_GRID, Z, horizon=0.0, frame_dt=0.1, **EAGER)
    with pytest.raises(ValueError, match="frame_dt must be a finite number > 0"):
        solve_avoid(CART, CART_GRID, Z, horizon=1.0, frame_dt=-0.1, **EAGER)
    with pytest.raises(ValueError, match=r"target_values has shape \(5,\)"):
        solve_reach_tube(CART, CART_GRID, torch.zeros(5), horizon=1.0, frame_dt=0.1, **EAGER)
    with pytest.raises(ValueError, match="gamma must be a finite number > 0"):
        solve_rclvf(CART, CART_GRID, Z, gamma=0.0, frame_dt=0.1, **EAGER)
    with pytest.raises(ValueError, match="non-finite"):
        solve_avoid_forever(CART, CART_GRID, Z / 0.0, frame_dt=0.1, **EAGER)
