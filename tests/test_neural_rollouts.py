"""Rollout bounds (neural_ras.neural.rollouts) are upper bounds of the reach value: never below the closed
form on the cart, never below the grid value on the double integrator (with and without its disturbance,
the disturbed one through the drift margin), tight where the rolled-out control is optimal; a disturbance
the bound cannot handle is refused; the module adds the hinge for supervision=rollouts."""

from __future__ import annotations

import functools
import math

import pytest
import torch

from neural_ras.dynamics.systems.double_integrator import DoubleIntegrator
from neural_ras.grid.settings import SolverSettings
from neural_ras.ground_truth import solve_value
from neural_ras.neural.module import ValueFunctionModule, build_network
from neural_ras.neural.residuals import value_spec
from neural_ras.neural.rollouts import disturbance_drift_rate, reach_upper_bounds
from neural_ras.problem import load_problem

pytestmark = pytest.mark.usefixtures("one_thread")


def _network(problem, spec, zero_output: bool):
    net = build_network(problem, spec, {"width": 16, "depth": 2, "first_omega_0": 10.0}, "exact").double()
    if zero_output:  # V = l(x) + 0: the controller steers down the target function's gradient
        with torch.no_grad():
            net.siren.output.weight.zero_()
    return net


def _box(problem):
    return (torch.tensor(problem.grid.lo, dtype=torch.float64), torch.tensor(problem.grid.hi, dtype=torch.float64))


def cart_reach_value(x: torch.Tensor, tau: torch.Tensor, rho: float = 0.5) -> torch.Tensor:
    """docs/architecture.md, "Closed forms": the cart's reach value of {|x| <= rho} with tau to go."""
    z = x.abs()
    inner = torch.clamp(1 - (1 - z) * torch.exp(tau), min=0.0) - rho
    return torch.where(z < 1, inner, z - rho)


@pytest.mark.parametrize("zero_output", [True, False])
def test_cart_bounds_are_never_below_the_closed_form_and_tight_for_the_optimal_control(zero_output):
    problem = load_problem("cart1d", {"shape": [41]})
    spec = value_spec(problem, "reach_1")
    lo, hi = _box(problem)
    starts = lo + (hi - lo) * torch.rand(400, 1, dtype=torch.float64)
    states, tau, bounds = reach_upper_bounds(
        _network(problem, spec, zero_output), problem.dynamics, spec.terminal, starts, 1.0, dt=0.02
    )
    assert states.shape == (51 * 400, 1) and tau.shape == bounds.shape == (51 * 400,)
    assert float(tau[:400].min()) == 1.0 and float(tau[-400:].max()) == 0.0
    exact = cart_reach_value(states[:, 0], tau)
    assert float((bounds - exact).min()) >= -1e-9
    assert (bounds <= spec.terminal(states) + 1e-12).all()  # each point's own r is in its suffix
    if zero_output:  # u = -sign(x) is the optimal control: the bound is the value, up to its sampling in time
        assert float((bounds - exact).max()) <= 0.02


@functools.cache
def _di_reference(problem_name: str):
    problem = load_problem(problem_name, {"shape": [101, 101]})
    return problem, solve_value(problem, "reach_1", SolverSettings(accuracy="high"))


@pytest.mark.parametrize("problem_name", ["paper_di1", "paper_di3"])
def test_double_integrator_bounds_are_never_below_the_grid_value(problem_name):
    problem, grid_value = _di_reference(problem_name)
    spec = value_spec(problem, "reach_1")
    rate = disturbance_drift_rate(problem.dynamics, *_box(problem))
    assert rate == (0.0 if problem_name == "paper_di1" else pytest.approx(0.2))
    lo, hi = _box(problem)
    starts = lo + 0.9 * (hi - lo) * torch.rand(300, 2, dtype=torch.float64) + 0.05 * (hi - lo)
    for zero_output in (True, False):
        states, tau, bounds = reach_upper_bounds(_network(problem, spec, zero_output), problem.dynamics,
                                                 spec.terminal, starts, 1.0, dt=0.05, drift_rate=rate)
        inside = problem.grid.contains(states)
        for k in range(21):  # rollout step k: every point has tau = 1 - k / 20 to go
            rows = slice(300 * k, 300 * (k + 1))
            keep = inside[rows]
            grid = grid_value.value(states[rows][keep], -float(tau[rows][0]))
            # the grid value's own error: it overestimates the value near its kinks by up to 0.09 on these 101^2
            # nodes (at the worst start, (0.46, -0.96): 0.086 / 0.023 / 0.009 on 101^2 / 201^2 / 401^2 nodes)
            gap = bounds[rows][keep] - grid
            assert float(gap.min()) >= -0.1 and float((gap < -0.02).float().mean()) < 0.08, (zero_output, k)


def test_the_drift_margin_is_what_keeps_disturbed_bounds_above_the_value():
    problem, grid_value = _di_reference("paper_di3")
    spec = value_spec(problem, "reach_1")
    lo, hi = _box(problem)
    starts = lo + 0.9 * (hi - lo) * torch.rand(300, 2, dtype=torch.float64) + 0.05 * (hi - lo)
    states, _, bounds = reach_upper_bounds(_network(problem, spec, True), problem.dynamics, spec.terminal,
                                           starts, 1.0, dt=0.05, drift_rate=0.0)
    keep = problem.grid.contains(states[:300])
    gap = bounds[:300][keep] - grid_value.value(states[:300][keep], -1.0)
    assert float(gap.min()) < -0.2  # without the margin the undisturbed rollout claims too much


class _CoupledIntegrator(DoubleIntegrator):
    """``x1' = x2``, ``x2' = u + d``: the disturbance moves ``x2``, which drives ``x1``."""

    def disturbance_matrix(self, states):
        g = states.new_zeros(*states.shape, self.disturbance_dim)
        g[..., 1, 0] = 1.0
        return g

    def dynamics(self, states, controls, disturbances=None):
        return torch.stack([states[..., 1], controls[..., 0]], dim=-1)


def test_a_coupled_disturbance_is_refused():
    lo, hi = torch.tensor([-2.0, -2.0], dtype=torch.float64), torch.tensor([2.0, 2.0], dtype=torch.float64)
    assert disturbance_drift_rate(DoubleIntegrator(1.0, 0.0), lo, hi) == 0.0
    with pytest.raises(ValueError, match="constant, additive disturbance"):
        disturbance_drift_rate(_CoupledIntegrator(1.0, 0.2), lo, hi)
    dubins = load_problem("paper_dubins_pi", {"shape": [11, 11, 10]})
    assert disturbance_drift_rate(dubins.dynamics, *_box(dubins)) == pytest.approx(0.2 * math.sqrt(2))


def test_module_adds_the_hinge_for_reach_tubes_only():
    cart = {"name": "cart_sup", "dynamics": {"system": "cart1d", "params": {"control_bound": 1.0}},
            "targets": [{"type": "ball", "center": [0.0], "radius": 0.5}], "reach_times": [0.0, 1.0],
            "poi": [0.0], "gamma": 0.5, "hat_gamma": 0.3, "grid": {"lo": [-2.0], "hi": [2.0], "shape": [41]}}
    base = {"problem": cart, "model": {"width": 8, "depth": 1}, "sampler": {"batch_size": 32, "curriculum_steps": 0}}
    supervised = ValueFunctionModule(**base, value="reach_1", supervision={"kind": "rollouts", "count": 16,
                                                                           "dt": 0.1, "every": 2})
    plain = ValueFunctionModule(**base, value="reach_1")
    plain.load_state_dict(supervised.state_dict())
    with torch.no_grad():  # a network far above every bound, so the hinge is active
        for module in (supervised, plain):
            module.net.siren.output.bias.fill_(3.0)
    loss = supervised.loss_at(4)
    assert "supervision" in supervised.last_terms and float(supervised.last_terms["supervision"]) > 1.0
    assert float(loss) > float(plain.loss_at(4))
    supervised.loss_at(5)  # every 2 steps: none at step 5
    assert "supervision" not in supervised.last_terms
    with pytest.raises(ValueError, match="reach tubes only"):
        ValueFunctionModule(**{**base, "value_settings": {"horizon": 2.0, "rclvf_offset": 0.0}}, value="rclvf",
                            supervision={"kind": "rollouts"})
