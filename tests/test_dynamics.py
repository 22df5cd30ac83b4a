"""Dynamics: closed-form Hamiltonian and optimal inputs against brute force over box vertices."""

from __future__ import annotations

import itertools
import math

import pytest
import torch

from neural_ras.dynamics import (
    SYSTEMS,
    ControlAffineDynamics,
    DoubleIntegrator,
    Dubins3D,
    Dubins4D,
    make_dynamics,
    register_system,
)

ALL = [
    make_dynamics("cart1d"),
    make_dynamics("single_integrator", dim=3, control_bound=0.7),
    make_dynamics("double_integrator", disturbance_bound=0.2),
    make_dynamics("double_integrator"),
    make_dynamics("dubins3d", speed=1.3, control_bound=0.5, disturbance_bound=0.2),
    make_dynamics("dubins4d"),
    make_dynamics("dubins4d", turn_rate_bound=0.6, acceleration_bound=1.5, disturbance_bound=0.0),
]


def _vertices(lo: tuple[float, ...], hi: tuple[float, ...]) -> torch.Tensor:
    if not lo:
        return torch.zeros(1, 0, dtype=torch.float64)
    return torch.tensor(list(itertools.product(*zip(lo, hi))), dtype=torch.float64)


@pytest.mark.parametrize("dyn", ALL, ids=repr)
def test_hamiltonian_equals_min_max_over_box_vertices(dyn: ControlAffineDynamics) -> None:
    states = torch.randn(64, dyn.state_dim, dtype=torch.float64)
    grads = torch.randn(64, dyn.state_dim, dtype=torch.float64)
    us = _vertices(dyn.control_lo, dyn.control_hi)
    ds = _vertices(dyn.disturbance_lo, dyn.disturbance_hi)
    # The Hamiltonian is linear in u and d, so min/max over the box are attained at vertices.
    vals = torch.stack(
        [
            torch.stack(
                [(grads * dyn.dynamics(states, u.expand(64, -1), d.expand(64, -1))).sum(-1) for d in ds], -1
            ).max(-1).values
            for u in us
        ],
        -1,
    ).min(-1).values
    torch.testing.assert_close(dyn.hamiltonian(states, grads), vals)
    u_star = dyn.optimal_control(states, grads)
    d_star = dyn.optimal_disturbance(states, grads)
    torch.testing.assert_close((grads * dyn.dynamics(states, u_star, d_star)).sum(-1), vals)


@pytest.mark.parametrize("dyn", ALL, ids=repr)
def test_closed_form_dynamics_equal_the_generic_affine_form(dyn: ControlAffineDynamics) -> None:
    """Systems that override ``dynamics`` for speed must give exactly ``f + G_u u + G_d d``."""
    states = torch.randn(5, 7, dyn.state_dim, dtype=torch.float64)
    controls = torch.randn(5, 7, dyn.control_dim, dtype=torch.float64)
    disturbances = torch.randn(5, 7, dyn.disturbance_dim, dtype=torch.float64)
    for d in (disturbances, None):
        generic = ControlAffineDynamics.dynamics(dyn, states, controls, d)
        torch.testing.assert_close(dyn.dynamics(states, controls, d), generic, rtol=0, atol=0)


@pytest.mark.parametrize("dyn", ALL, ids=repr)
def test_max_speed_bounds_every_vertex_velocity(dyn: ControlAffineDynamics) -> None:
    states = torch.randn(32, dyn.state_dim, dtype=torch.float64)
    speed = dyn.max_speed(states)
    for u in _vertices(dyn.control_lo, dyn.control_hi):
        for d in _vertices(dyn.disturbance_lo, dyn.disturbance_hi):
            v = dyn.dynamics(states, u.expand(32, -1), d.expand(32, -1)).abs()
            assert bool((v <= speed + 1e-12).all())


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_batched_leading_dims_and_dtype(dtype: torch.dtype) -> None:
    dyn = Dubins3D(disturbance_bound=0.2)
    states = torch.randn(4, 5, 3, dtype=dtype)
    grads = torch.randn(4, 5, 3, dtype=dtype)
    assert dyn.hamiltonian(states, grads).shape == (4, 5)
    assert dyn.hamiltonian(states, grads).dtype == dtype
    assert dyn.control_matrix(states).shape == (4, 5, 3, 1)
    assert dyn.disturbance_matrix(states).shape == (4, 5, 3, 2)
    flat = dyn.hamiltonian(states.reshape(-1, 3), grads.reshape(-1, 3)).reshape(4, 5)
    torch.testing.assert_close(dyn.hamiltonian(states, grads), flat)


def test_double_integrator_equations() -> None:
    dyn = DoubleIntegrator(control_bound=1.0, disturbance_bound=0.2)
    x = torch.tensor([[0.3, -0.7]], dtype=torch.float64)
    dx = dyn.dynamics(x, torch.tensor([[0.5]], dtype=torch.float64), torch.tensor([[0.1]], dtype=torch.float64))
    torch.testing.assert_close(dx, torch.tensor([[-0.7 + 0.1, 0.5]], dtype=torch.float64))
    assert DoubleIntegrator().disturbance_dim == 0


def test_dubins_uses_the_heading_in_the_drift() -> None:
    dyn = Dubins3D(speed=2.0)
    x = torch.tensor([[0.0, 0.0, 0.4]], dtype=torch.float64)
    f = dyn.drift(x)
    heading = torch.tensor(0.4, dtype=torch.float64)
    expected = torch.stack([2 * torch.cos(heading), 2 * torch.sin(heading), torch.zeros_like(heading)])
    torch.testing.assert_close(f, expected.reshape(1, 3))
    assert dyn.periodic_dims == (2,)


def test_dubins4d_equations_shapes_and_boxes() -> None:
    dyn = Dubins4D()
    assert (dyn.state_dim, dyn.control_dim, dyn.disturbance_dim, dyn.periodic_dims) == (4, 2, 1, (2,))
    assert dyn.control_lo == (-1.0, -1.0) and dyn.control_hi == (1.0, 1.0)
    assert dyn.disturbance_lo == (-0.25,) and dyn.disturbance_hi == (0.25,)
    x = torch.tensor([[0.5, -1.0, 0.3, 1.5]], dtype=torch.float64)
    u = torch.tensor([[-0.4, 0.7]], dtype=torch.float64)
    d = torch.tensor([[0.2]], dtype=torch.float64)
    heading = torch.tensor(0.3, dtype=torch.float64)
    expected = torch.stack([1.5 * torch.cos(heading), 1.5 * torch.sin(heading), torch.tensor(-0.4, dtype=torch.float64),
                            torch.tensor(0.9, dtype=torch.float64)])
    torch.testing.assert_close(dyn.dynamics(x, u, d), expected.reshape(1, 4))
    torch.testing.assert_close(dyn.dynamics(x, u)[0, 3], torch.tensor(0.7, dtype=torch.float64))
    states = torch.randn(3, 5, 4)
    assert dyn.drift(states).shape == (3, 5, 4)
    assert dyn.control_matrix(states).shape == (3, 5, 4, 2)
    assert dyn.disturbance_matrix(states).shape == (3, 5, 4, 1)
    assert dyn.hamiltonian(states, torch.randn(3, 5, 4)).shape == (3, 5)
    assert Dubins4D(disturbance_bound=0.0).disturbance_matrix(states).shape == (3, 5, 4, 0)
    for key in ("turn_rate_bound", "acceleration_bound"):
        with pytest.raises(ValueError, match=f"{key} must be a finite number > 0"):
            Dubins4D(**{key: 0.0})
    with pytest.raises(ValueError, match=r"disturbance_bound must be a finite number >= 0, got -0\.1"):
        Dubins4D(disturbance_bound=-0.1)


def test_dubins4d_max_speed_bounds_the_velocity_on_a_grid_of_states() -> None:
    """Over the nodes of a grid in (x, y, heading, speed) and every box corner, ``|x'_i| <= alpha_i(x)``, with
    equality in the heading and speed rows (``u1 = 1``; ``u2 = 1`` with ``d = 0.25``)."""
    dyn = Dubins4D()
    axes = [torch.linspace(-2, 2, 3), torch.linspace(-2, 2, 3), torch.linspace(-math.pi, math.pi, 13),
            torch.linspace(-1, 2, 7)]
    states = torch.cartesian_prod(*axes).to(torch.float64)
    speed = dyn.max_speed(states)
    worst = torch.zeros_like(states)
    for u in _vertices(dyn.control_lo, dyn.control_hi):
        for d in _vertices(dyn.disturbance_lo, dyn.disturbance_hi):
            v = dyn.dynamics(states, u.expand(len(states), -1), d.expand(len(states), -1)).abs()
            assert bool((v <= speed + 1e-12).all())
            worst = torch.maximum(worst, v)
    torch.testing.assert_close(worst, speed)
    assert float(speed[:, :2].max()) == pytest.approx(2.0)


class Pendulum(ControlAffineDynamics):
    """The README's example of a user-defined system: a torque-limited pendulum."""

    def __init__(self, max_torque: float = 2.0) -> None:
        super().__init__(2, [-max_torque], [max_torque], periodic_dims=[0])

    def drift(self, states):
        return torch.stack([states[..., 1], -torch.sin(states[..., 0])], dim=-1)

    def control_matrix(self, states):
        g = states.new_zeros(*states.shape, 1)
        g[..., 1, 0] = 1.0
        return g


def test_user_defined_system_in_a_few_lines() -> None:
    register_system("pendulum_test", Pendulum)
    try:
        dyn = make_dynamics("pendulum_test", max_torque=1.5)
        x = torch.tensor([[0.5, 0.2]], dtype=torch.float64)
        p = torch.tensor([[1.0, -2.0]], dtype=torch.float64)
        expected = 0.2 * 1.0 + (-2.0) * (-torch.sin(torch.tensor(0.5, dtype=torch.float64))) - 2.0 * 1.5
        torch.testing.assert_close(dyn.hamiltonian(x, p), expected.reshape(1))
        assert dyn.max_speed(x)[0, 1] == pytest.approx(abs(torch.sin(torch.tensor(0.5)).item()) + 1.5, rel=1e-6)
    finally:
        SYSTEMS.pop("pendulum_test")


def test_bad_systems_raise_clear_errors() -> None:
    with pytest.raises(ValueError, match="unknown system 'nope'"):
        make_dynamics("nope")
    with pytest.raises(ValueError, match="bad parameters"):
        make_dynamics("cart1d", wheels=4)
    with pytest.raises(ValueError, match="disturbance_bound must be a finite number >= 0"):
        DoubleIntegrator(disturbance_bound=-0.1)
    with pytest.raises(ValueError, match="above hi"):
        make_dynamics("cart1d", control_bound=-1.0)
    with pytest.raises(TypeError, match="not a ControlAffineDynamics"):
        register_system("bad", dict)
