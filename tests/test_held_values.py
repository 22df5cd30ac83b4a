"""The proof's own certificate values (``proof.certificate=held``): on the disturbed cart, whose RAS set has a
closed form (tests/test_sound_mode.py), the held-step programme's set at ``s = 0`` is the closed form's to within
two grid cells, and its frames are asked in the sweep's order only."""

from __future__ import annotations

import math

import pytest
import torch

from neural_ras.certification.proof.bounds import candidate_controls
from neural_ras.certification.proof.held_values import held_values
from neural_ras.certification.proof.settings import ProofSettings
from neural_ras.certification.proof.sweep import proof_step
from neural_ras.grid.settings import SolverSettings
from neural_ras.ground_truth import solve_value
from neural_ras.problem import load_problem

SHAPE = 101
H = 4.0 / (SHAPE - 1)
C = 0.7


def tube(a: float, b: float, tau: float) -> tuple[float, float]:
    return (a + C) * math.exp(-tau) - C, (b - C) * math.exp(-tau) + C


@pytest.fixture(scope="module")
def cart():
    problem = load_problem("cart1d_disturbed", {"shape": [SHAPE]})
    settings = SolverSettings(control_reserve=0.0, chain_margin_cells=0.0)
    with torch.inference_mode(False):
        rclvf = solve_value(problem, "rclvf", settings)
        finish = solve_value(problem, "finish", settings, dependencies={"rclvf": rclvf})
    controls = candidate_controls(problem.dynamics, 5)
    delta = proof_step(problem, controls, ProofSettings(held_cells=4.0))
    values, _ = held_values(problem, controls, delta, rclvf.frame(0.0), float(finish.meta["im_level"]))
    return problem, values, delta


def _walk(problem, values, delta) -> torch.Tensor:
    """Every frame in the sweep's order (each value from its deadline back to its start); chain_1's first."""
    for name in ("finish", "chain_2", "chain_1"):
        start, deadline = problem.value_window(name)
        for j in range(round((deadline - start) / delta) + 1):
            nodes = values[name].frame(-j * delta)
    return nodes


def test_the_held_step_values_recover_the_carts_closed_form_set(cart):
    problem, values, delta = cart
    nodes = _walk(problem, values, delta)
    states = torch.linspace(-1.0, 1.0, 4001, dtype=torch.float64).unsqueeze(-1)
    inside = states[problem.grid.interpolate(nodes, states) <= 0, 0]
    lo, hi = tube(0.15, min(0.45, tube(-0.35, -0.05, 1.0)[1]), 0.5)
    assert inside.numel() == int(((states[:, 0] >= inside.min()) & (states[:, 0] <= inside.max())).sum())
    assert abs(float(inside.min()) - lo) <= 2 * H and abs(float(inside.max()) - hi) <= 2 * H


def test_the_frames_are_asked_backwards_a_step_at_a_time(cart):
    _, values, delta = cart
    finish = values["finish"]
    with pytest.raises(ValueError, match="computed backwards, a step at a time"):
        finish.frame(-5 * delta)
    with pytest.raises(ValueError, match="kept at -k"):
        finish.frame(-0.5 * delta)
