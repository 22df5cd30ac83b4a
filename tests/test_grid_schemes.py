"""Upwind schemes, ghost cells and the LF Hamiltonian: exactness, orders, references, errors."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
import torch

from neural_ras.domain import Grid
from neural_ras.dynamics import Dubins3D, make_dynamics
from neural_ras.grid.boundary import pad, warn_if_touches_edge
from neural_ras.grid.hamiltonian import GridHamiltonian
from neural_ras.grid.schemes import SCHEMES, WENO_EPS, get_scheme

NAMES = ["upwind1", "eno2", "weno3", "weno5"]


def _periodic_sine(n: int) -> tuple[torch.Tensor, float, torch.Tensor]:
    x = torch.arange(n, dtype=torch.float64) * (2 * math.pi / n)
    return torch.sin(x), 2 * math.pi / n, torch.cos(x)


@pytest.mark.parametrize("name", NAMES)
def test_linear_functions_are_differentiated_exactly_inside(name):
    x = torch.linspace(-1, 1, 41, dtype=torch.float64)
    values = torch.stack([3.0 * x - 0.7, -2.0 * x + 0.1], dim=1)  # (41, 2): differentiate along dim 0
    left, right = get_scheme(name).function(values, 0, float(x[1] - x[0]), False)
    w = get_scheme(name).width
    inner = slice(w, -w)
    expected = torch.tensor([3.0, -2.0], dtype=torch.float64)
    assert torch.allclose(left[inner], expected.expand_as(left[inner]), atol=1e-12)
    assert torch.allclose(right[inner], expected.expand_as(right[inner]), atol=1e-12)


@pytest.mark.parametrize(("name", "min_order"), [("upwind1", 0.95), ("eno2", 1.9), ("weno3", 2.0), ("weno5", 4.5)])
def test_one_sided_derivative_order_on_a_periodic_sine(name, min_order):
    errors, spacings = [], []
    for n in (40, 80, 160, 320):
        values, dx, exact = _periodic_sine(n)
        left, right = get_scheme(name).function(values, 0, dx, True)
        errors.append(max(float((left - exact).abs().max()), float((right - exact).abs().max())))
        spacings.append(dx)
    order = np.polyfit(np.log(spacings), np.log(errors), 1)[0]
    assert order >= min_order, (name, errors, order)


def _weno5_reference(phi: np.ndarray, i: int, dx: float) -> tuple[float, float]:
    """Osher-Fedkiw eqs. 3.28-3.39 node by node (slow, obvious)."""

    def side(v1, v2, v3, v4, v5):
        p1 = v1 / 3 - 7 * v2 / 6 + 11 * v3 / 6
        p2 = -v2 / 6 + 5 * v3 / 6 + v4 / 3
        p3 = v3 / 3 + 5 * v4 / 6 - v5 / 6
        s1 = 13 / 12 * (v1 - 2 * v2 + v3) ** 2 + 1 / 4 * (v1 - 4 * v2 + 3 * v3) ** 2
        s2 = 13 / 12 * (v2 - 2 * v3 + v4) ** 2 + 1 / 4 * (v2 - v4) ** 2
        s3 = 13 / 12 * (v3 - 2 * v4 + v5) ** 2 + 1 / 4 * (3 * v3 - 4 * v4 + v5) ** 2
        a = [0.1 / (s1 + WENO_EPS) ** 2, 0.6 / (s2 + WENO_EPS) ** 2, 0.3 / (s3 + WENO_EPS) ** 2]
        return (a[0] * p1 + a[1] * p2 + a[2] * p3) / sum(a)

    d = lambda j: (phi[j] - phi[j - 1]) / dx  # noqa: E731 - backward difference at node j
    left = side(d(i - 2), d(i - 1), d(i), d(i + 1), d(i + 2))
    right = side(d(i + 3), d(i + 2), d(i + 1), d(i), d(i - 1))
    return left, right


def test_weno5_matches_a_node_by_node_reference_on_a_kinked_function():
    x = np.linspace(-1, 1, 50)
    phi = np.abs(x - 0.1) + 0.3 * np.sin(4 * x)
    left, right = get_scheme("weno5").function(torch.from_numpy(phi), 0, x[1] - x[0], False)
    for i in range(3, 46):
        ref = _weno5_reference(phi, i, x[1] - x[0])
        assert left[i].item() == pytest.approx(ref[0], rel=1e-12, abs=1e-12)
        assert right[i].item() == pytest.approx(ref[1], rel=1e-12, abs=1e-12)


@pytest.mark.parametrize("name", NAMES)
def test_schemes_act_along_the_requested_dimension(name):
    g = torch.Generator().manual_seed(0)
    values = torch.randn(7, 9, 11, dtype=torch.float64, generator=g)
    fn = get_scheme(name).function
    for dim in range(3):
        left, right = fn(values, dim, 0.1, dim == 2)
        moved = values.movedim(dim, 0)
        ref_left, ref_right = fn(moved.contiguous(), 0, 0.1, dim == 2)
        assert torch.equal(left, ref_left.movedim(0, dim)) and torch.equal(right, ref_right.movedim(0, dim))


def test_unknown_scheme_names_are_rejected():
    with pytest.raises(ValueError, match="unknown spatial scheme 'weno7'"):
        get_scheme("weno7")
    assert sorted(SCHEMES) == sorted(NAMES)


def test_periodic_padding_wraps():
    values = torch.arange(6, dtype=torch.float64)
    assert pad(values, 0, 2, True).tolist() == [4, 5, 0, 1, 2, 3, 4, 5, 0, 1]


def test_extrapolation_never_crosses_zero_or_shrinks():
    g = torch.Generator().manual_seed(1)
    for _ in range(50):
        values = torch.randn(2, 5, dtype=torch.float64, generator=g)
        padded = pad(values, 1, 3, False)
        for side, edge in ((padded[:, :3], values[:, :1]), (padded[:, -3:], values[:, -1:])):
            assert bool((torch.sign(side) * torch.sign(edge) >= 0).all())
            assert bool((side.abs() >= edge.abs() - 1e-15).all())


def test_extrapolation_is_linear_away_from_zero():
    values = torch.tensor([1.0, 1.5, 0.0, -2.0, -2.5], dtype=torch.float64)
    padded = pad(values, 0, 2, False)
    assert padded[:2].tolist() == [2.0, 1.5]  # edge 1 > 0, slope 0.5 -> grows outward
    assert padded[-2:].tolist() == [-3.0, -3.5]


def test_edge_warning_names_the_set_and_the_edge():
    grid = Grid((-1.0, 0.0), (1.0, 1.0), (11, 5), periodic_dims=(1,))
    x = grid.states()
    with pytest.warns(UserWarning, match=r"target 3 touches the domain edge at dim 0 high edge \(x0 = 1\)"):
        assert warn_if_touches_edge(0.9 - x[..., 0], grid, "target 3")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert not warn_if_touches_edge(x[..., 0].abs() - 0.5, grid, "target 1")  # periodic dim 1 is ignored


def test_grid_hamiltonian_equals_the_dynamics_hamiltonian():
    g = torch.Generator().manual_seed(2)
    for dynamics, grid in (
        (Dubins3D(speed=1.0, control_bound=1.0, disturbance_bound=0.2), Grid((-1, -1, -3), (1, 1, 3), (5, 6, 7), (2,))),
        (make_dynamics("double_integrator", disturbance_bound=0.2), Grid((-2, -2), (2, 2), (7, 9))),
        (make_dynamics("cart1d"), Grid((-2,), (2,), (9,))),
    ):
        ham = GridHamiltonian(dynamics, grid)
        p = torch.randn(*grid.shape, grid.ndim, dtype=torch.float64, generator=g)
        expected = dynamics.hamiltonian(grid.states(), p)
        assert torch.allclose(ham.hamiltonian(list(p.unbind(-1))), expected, atol=1e-12)


def test_dissipation_coefficients_and_time_step():
    dynamics = make_dynamics("double_integrator")
    grid = Grid((-2, -2), (2, 2), (41, 21))
    glob = GridHamiltonian(dynamics, grid, "global")
    assert glob.max_alpha == (2.0, 1.0)
    assert glob.time_step(0.75) == pytest.approx(0.75 / (2.0 / 0.1 + 1.0 / 0.2))
    local = GridHamiltonian(dynamics, grid, "local")
    assert torch.allclose(local.alpha[0], grid.states()[..., 1].abs())
    assert local.time_step(0.75) == pytest.approx(glob.time_step(0.75))
    with pytest.raises(ValueError, match="unknown dissipation 'medium'"):
        GridHamiltonian(dynamics, grid, "medium")
