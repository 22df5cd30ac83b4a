"""The warm start of init=coarse_grid: its batches carry the coarse grid's values at their own time levels
(the converged one at tau = T for a converged value), and its steps pull the network onto that grid value."""

from __future__ import annotations

import lightning as L
import pytest
import torch
from train_configs import cart_config

from neural_ras.grid.settings import SolverSettings
from neural_ras.ground_truth import solve_value
from neural_ras.neural.collocation import CollocationSampler
from neural_ras.neural.module import ValueFunctionModule
from neural_ras.neural.residuals import value_spec
from neural_ras.neural.sampler_options import SamplerOptions
from neural_ras.neural.warm_start import warm_start_batch
from neural_ras.problem import Problem

pytestmark = pytest.mark.usefixtures("one_thread")

CART = cart_config("cart_warm", 81, rclvf_offset=0.0)


def _grid_value(name: str):
    return solve_value(Problem.from_config(CART), name, SolverSettings(accuracy="high"))


def test_warm_start_batch_reads_the_grid_at_its_time_levels():
    problem = Problem.from_config(CART)
    spec = value_spec(problem, "reach_1")
    options = SamplerOptions(batch_size=400, curriculum_steps=0, seed=3)
    sampler = CollocationSampler(problem.grid.lo, problem.grid.hi, spec.horizon, options, band_level=0.0)
    grid = _grid_value("reach_1")
    states, tau, targets = warm_start_batch(sampler, spec, grid, 7, levels=4)
    assert states.shape == (400, 1) and tau.unique().numel() == 4
    levels = tau.unique()
    assert float(levels.min()) >= 0 and float(levels.max()) <= 1.0
    assert float(levels[1] - levels[0]) == pytest.approx(0.25)
    for level in levels:
        rows = tau == level
        assert torch.allclose(targets[rows], grid.value(states[rows], -float(level)))
    again = warm_start_batch(sampler, spec, grid, 7, levels=4)
    assert all(torch.equal(a, b) for a, b in zip(again, (states, tau, targets)))
    assert not torch.equal(warm_start_batch(sampler, spec, grid, 8, levels=4)[1], tau)


def test_converged_values_are_warm_started_at_the_horizon_under_the_cap():
    problem = Problem.from_config(CART)
    spec = value_spec(problem, "rclvf", horizon=3.0, divergence_cap=2.2)
    options = SamplerOptions(batch_size=300, curriculum_steps=0)
    sampler = CollocationSampler(problem.grid.lo, problem.grid.hi, spec.horizon, options, band_level=0.0)
    grid = _grid_value("rclvf")
    states, tau, targets = warm_start_batch(sampler, spec, grid, 0, levels=3)
    assert (tau == 3.0).all() and float(targets.max()) <= 2.2
    inside = grid.value(states, 0.0) < 2.2
    assert torch.allclose(targets[inside], grid.value(states, 0.0)[inside])


def test_warm_start_steps_pull_the_network_onto_the_grid_value():
    grid = _grid_value("reach_1")
    module = ValueFunctionModule(
        problem=CART, value="reach_1", model={"width": 32, "depth": 2, "first_omega_0": 10.0},
        sampler={"batch_size": 256, "seed": 0}, optim={"lr": 1e-3, "lr_final": 1e-3},
        init={"kind": "coarse_grid", "steps": 150, "levels": 4}, warm_start=grid,
    )
    x = torch.linspace(-1.9, 1.9, 200, dtype=torch.float64).unsqueeze(-1)

    def error() -> float:
        return float((module.value_function().value(x, -1.0) - grid.value(x, -1.0)).abs().mean())

    before = error()
    trainer = L.Trainer(max_steps=150, accelerator="cpu", logger=False, enable_checkpointing=False,
                        enable_progress_bar=False, enable_model_summary=False, inference_mode=False,
                        limit_val_batches=0)
    trainer.fit(module)
    assert "warm_start" in module.last_terms
    assert error() < 0.3 * before, (before, error())
    with pytest.raises(ValueError, match="pass warm_start"):
        ValueFunctionModule(problem=CART, value="reach_1", sampler={"batch_size": 8},
                            init={"kind": "coarse_grid", "steps": 5}).loss_at(0)
