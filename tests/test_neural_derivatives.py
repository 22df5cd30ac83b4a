"""The closed-form input derivatives of a value network (neural_ras.neural.derivatives) equal autograd's to
round-off in float64, with random weights and inputs, for every residual kind (robust mode's chained values
with a random target field), both boundaries, plain and periodic state dims; and so do the parameter
gradients of the residual loss built on them."""

from __future__ import annotations

import functools

import pytest
import torch

from neural_ras.neural.derivatives import terminal_with_gradient, value_with_input_derivatives
from neural_ras.neural.module import ValueFunctionModule, build_network
from neural_ras.neural.residuals import hji_residual, make_chained_terminal, value_spec
from neural_ras.problem import Problem, load_problem

# the double integrator with a timed obstacle (a finite-window avoid value) beside the paper's sets
DI_AVOID = {
    "name": "di_avoid",
    "dynamics": {"system": "double_integrator", "params": {"control_bound": 1.0, "disturbance_bound": 0.2}},
    "targets": [{"type": "ball", "center": [0.0, 0.0], "radius": 0.5}],
    "reach_times": [0.0, 1.0],
    "obstacles": [{"type": "box", "lo": [0.5, -0.5], "hi": [1.0, 0.5]}],
    "avoid_times": [0.0, 1.0],
    "forever_obstacle": {"type": "ball", "center": [0.0, 1.0], "radius": 0.5},
    "poi": [0.0, 0.0],
    "gamma": 0.2,
    "hat_gamma": 0.1,
    "grid": {"lo": [-2.0, -2.0], "hi": [2.0, 2.0], "shape": [21, 21]},
}

CASES = [
    ("di_avoid", "reach_1", {}),
    ("di_avoid", "avoid_1", {}),
    ("di_avoid", "avoid_forever", {"horizon": 3.0}),
    ("di_avoid", "rclvf", {"horizon": 20.0, "rclvf_offset": 0.25, "divergence_cap": 10.0}),
    ("di_avoid", "chain_1", {"chained": 0}),
    ("di_avoid", "finish", {"chained": 0}),
    ("paper_dubins_pi", "reach_2", {}),
    ("paper_dubins_pi", "rclvf", {"horizon": 20.0, "divergence_cap": 15.0}),
]


@functools.cache
def _problem(name: str) -> Problem:
    return Problem.from_config(DI_AVOID) if name == "di_avoid" else load_problem(name, {"shape": [11, 11, 10]})


def _random_network(problem: Problem, spec, boundary: str, one_sided: bool = False) -> torch.nn.Module:
    net = build_network(problem, spec, {"width": 24, "depth": 3, "first_omega_0": 10.0, "output_scale": 3.0},
                        boundary, one_sided).double()
    with torch.no_grad():  # weights and biases off their initial values, each entry scaled by 0.5 .. 2
        for param in net.parameters():
            param.mul_(0.5 + 1.5 * torch.rand_like(param)).add_(0.05 * torch.randn_like(param))
    return net


def _points(problem: Problem, horizon: float, count: int = 300) -> tuple[torch.Tensor, torch.Tensor]:
    lo = torch.tensor(problem.grid.lo, dtype=torch.float64)
    hi = torch.tensor(problem.grid.hi, dtype=torch.float64)
    states = lo + (hi - lo) * torch.rand(count, len(lo), dtype=torch.float64)
    return states, horizon * torch.rand(count, dtype=torch.float64)


@pytest.mark.parametrize("mode", ["reverse", "forward"])
@pytest.mark.parametrize(("boundary", "one_sided"), [("exact", False), ("soft", False), ("exact", True)])
@pytest.mark.parametrize(("problem_name", "value", "settings"), CASES)
def test_closed_form_derivatives_equal_autograd(problem_name, value, settings, boundary, one_sided, mode):
    problem = _problem(problem_name)
    if "chained" in settings:  # a robust value: a random target field, interpolated on the problem grid
        field = 0.5 * torch.randn(problem.grid.shape, dtype=torch.float64)
        settings = {"chained": make_chained_terminal(problem, value, field, 0.3 if value == "finish" else None)}
    spec = value_spec(problem, value, **settings)
    if one_sided and spec.at_deadline:
        with pytest.raises(ValueError, match="at the deadline"):
            _random_network(problem, spec, boundary, one_sided)
        return
    net = _random_network(problem, spec, boundary, one_sided)
    states, tau = _points(problem, spec.horizon)
    reference = net.with_gradients(states, tau, create_graph=True)
    closed = value_with_input_derivatives(net, states, tau, *terminal_with_gradient(spec.terminal, states), mode)
    for ref, got, name in zip(reference, closed, ("V", "dV/dx", "dV/dtau")):
        assert got.shape == ref.shape, name
        scale = float(ref.abs().max())
        assert float((got - ref).abs().max()) <= 1e-11 * max(scale, 1.0), name
        assert scale > 1e-3, f"{name} is trivially small"
    params = list(net.parameters())
    loss_ref = hji_residual(spec, problem.dynamics, states, *reference).square().mean()
    loss = hji_residual(spec, problem.dynamics, states, *closed).square().mean()
    assert float(abs(loss - loss_ref)) <= 1e-11 * float(loss_ref)
    for g_ref, g in zip(torch.autograd.grad(loss_ref, params), torch.autograd.grad(loss, params)):
        assert float((g - g_ref).abs().max()) <= 1e-10 * float(g_ref.abs().max())


@pytest.mark.parametrize(("value", "settings"), [("reach_1", {}), ("rclvf", {"horizon": 20.0, "rclvf_offset": 0.25})])
def test_one_sided_networks_keep_the_bound_of_their_value(value, settings):
    problem = _problem("di_avoid")
    spec = value_spec(problem, value, **settings)
    net = _random_network(problem, spec, "exact", one_sided=True)
    states, tau = _points(problem, spec.horizon, 2000)
    with torch.no_grad():
        gap = net(states, tau) - spec.terminal(states)
    assert (gap <= 0).all() if value == "reach_1" else (gap >= 0).all()
    assert float(gap.abs().max()) > 0.1  # not the terminal function itself


def test_encoding_jacobian_matches_autograd_on_the_periodic_seam():
    problem = _problem("paper_dubins_pi")
    spec = value_spec(problem, "reach_1")
    enc = build_network(problem, spec, {"width": 8, "depth": 1}, "exact").encoding.double()
    states, tau = _points(problem, spec.horizon, 50)
    states[:5, 2] = problem.grid.lo[2]  # on the seam
    jac = enc.jacobian(states)
    x = states.clone().requires_grad_(True)
    t = tau.clone().requires_grad_(True)
    feats = enc(x, t)
    for f in range(feats.shape[1]):
        gx, gt = torch.autograd.grad(feats[:, f].sum(), (x, t), retain_graph=True)
        assert torch.allclose(jac[:3, :, f].t(), gx, atol=1e-14) and torch.allclose(jac[3, :, f], gt, atol=1e-14)


@pytest.mark.parametrize("mode", ["autograd", "reverse", "forward"])
def test_training_loss_is_the_same_for_every_derivative_mode(mode):
    base = {"problem": DI_AVOID, "value": "reach_1", "model": {"width": 16, "depth": 2},
            "sampler": {"batch_size": 64, "band_fraction": 0.25}}
    reference = ValueFunctionModule(**base, train_step={"derivatives": "autograd"}).double()
    module = ValueFunctionModule(**base, train_step={"derivatives": mode}).double()
    module.load_state_dict(reference.state_dict())
    assert module.step_options.derivatives == mode
    loss, loss_ref = module.loss_at(3), reference.loss_at(3)
    assert loss.dtype == torch.float64 and float(loss) == pytest.approx(float(loss_ref), rel=1e-12)
    grads = torch.autograd.grad(loss, list(module.parameters()))
    for g, g_ref in zip(grads, torch.autograd.grad(loss_ref, list(reference.parameters()))):
        assert torch.allclose(g, g_ref, rtol=1e-9, atol=1e-12 * float(g_ref.abs().max()))


def test_train_step_settings_are_checked():
    base = {"problem": DI_AVOID, "value": "reach_1", "model": {"width": 8, "depth": 1}, "sampler": {"batch_size": 8}}
    with pytest.raises(ValueError, match=r"train_step\.derivatives must be one of"):
        ValueFunctionModule(**base, train_step={"derivatives": "finite_differences"})
    with pytest.raises(ValueError, match="needs closed-form derivatives"):
        ValueFunctionModule(**base, train_step={"derivatives": "autograd", "compile": True})
    with pytest.raises(ValueError, match="unknown keys"):
        ValueFunctionModule(**base, train_step={"jit": True})
