"""A short training run lowers the residual loss and raises the IoU against the grid reference (a
reach tube; the R-CLVF and an avoid-forever value agree with the grid where they depart from their
terminal condition); the sampler is stateless (same points for the same seed, rank and step) and
follows its curriculum."""

from __future__ import annotations

import dataclasses

import lightning as L
import pytest
import torch
import yaml
from lightning.pytorch.callbacks import Callback
from train_configs import cart_config

from neural_ras.configs import config_dir
from neural_ras.grid.settings import SolverSettings
from neural_ras.ground_truth import solve_value
from neural_ras.metrics import GridReference, compare_on_reference, reference_from_value_function
from neural_ras.neural.collocation import CollocationSampler, select_band
from neural_ras.neural.module import ValueFunctionModule
from neural_ras.neural.sampler_options import SamplerOptions
from neural_ras.problem import Problem, load_problem

CART_CFG = cart_config("cart_short", 201)


pytestmark = pytest.mark.usefixtures("one_thread")


class _Losses(Callback):
    def __init__(self) -> None:
        self.losses: list[float] = []

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        self.losses.append(float(outputs["loss"]))


def _reference(name: str) -> GridReference:
    problem = load_problem("cart1d", {"shape": [201]})
    gvf = solve_value(problem, name, SolverSettings(accuracy="high"))
    return reference_from_value_function(gvf, problem.grid, [-1.0, -0.5], name=name)


def test_short_training_lowers_loss_and_raises_iou():
    torch.manual_seed(0)
    reference = _reference("reach_1")
    module = ValueFunctionModule(
        problem=CART_CFG,
        value="reach_1",
        model={"width": 32, "depth": 2, "first_omega_0": 10.0, "output_scale": 1.0},
        sampler={"batch_size": 256, "curriculum_steps": 0, "seed": 0},
        optim={"lr": 1e-3, "lr_final": 1e-4},
        reference=reference,
    )
    with torch.no_grad():  # start from a wrong value: V = r + 0.5 tau (the tube does not grow)
        module.net.siren.output.weight.zero_()
        module.net.siren.output.bias.fill_(0.5)
    before = compare_on_reference(module.value_function(), reference).summary()
    losses = _Losses()
    trainer = L.Trainer(max_steps=300, accelerator="cpu", logger=False, enable_checkpointing=False,
                        enable_progress_bar=False, enable_model_summary=False, inference_mode=False,
                        limit_val_batches=0, callbacks=[losses])
    trainer.fit(module)
    after = compare_on_reference(module.value_function(), reference).summary()
    first = sum(losses.losses[:10]) / 10
    last = sum(losses.losses[-10:]) / 10
    assert last < 0.1 * first, (first, last)
    assert before["iou"] < 0.9 and after["iou"] > 0.97, (before, after)
    assert after["false_safe"] < before["false_safe"] + 0.01


def test_sampler_is_stateless_and_rank_dependent():
    options = SamplerOptions(batch_size=128, curriculum_steps=10, pretrain_steps=2, terminal_fraction=0.25, seed=7)
    s = CollocationSampler([-2.0, -1.0], [2.0, 1.0], horizon=3.0, options=options, band_level=0.0)
    x1, t1 = s.sample(5, rank=0)
    x2, t2 = s.sample(5, rank=0)
    assert torch.equal(x1, x2) and torch.equal(t1, t2)
    x3, _ = s.sample(5, rank=1)
    x4, _ = s.sample(6, rank=0)
    assert not torch.equal(x1, x3) and not torch.equal(x1, x4)
    assert (x1[:, 0].abs() <= 2).all() and (x1[:, 1].abs() <= 1).all()
    assert s.pretraining(1) and s.tau_max(1) == 0.0 and float(s.sample(1)[1].abs().max()) == 0.0
    assert s.tau_max(2) == pytest.approx(0.3) and s.tau_max(11) == 3.0 and s.tau_max(500) == 3.0
    assert (t1[:32] == 0).all() and float(t1.max()) <= s.tau_max(5)


@pytest.mark.parametrize(
    ("horizon", "options", "band_level", "match"),
    [
        (-1.0, {}, 0.0, "horizon must be > 0"),
        (1.0, {"focus_lo": [0.5], "focus_hi": [1.5], "focus_fraction": 0.5}, 0.0, "sub-box of the domain"),
        (1.0, {"focus_lo": [0.5], "focus_hi": [0.5], "focus_fraction": 0.5}, 0.0, "sub-box of the domain"),
        (1.0, {"focus_lo": [0.0, 0.0], "focus_hi": [0.5, 0.5], "focus_fraction": 0.5}, 0.0, "sub-box of the domain"),
        (1.0, {"band_fraction": 0.5, "focus_lo": [0.0], "focus_hi": [0.5], "focus_fraction": 0.5}, 0.0,
         "no uniform point"),
        (1.0, {"band_level": 0.2}, 0.0, "must be the options' band_level"),
    ],
)
def test_sampler_rejects_settings_that_do_not_fit_its_domain(horizon, options, band_level, match):
    with pytest.raises(ValueError, match=match):
        CollocationSampler([0.0], [1.0], horizon, SamplerOptions(**{"batch_size": 4, **options}), band_level)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"batch_size": 0}, "sampler.batch_size must be an integer >= 1"),
        ({"terminal_fraction": 1.0}, r"sampler.terminal_fraction must be in \[0, 1\)"),
        ({"curriculum_steps": -1}, "sampler.curriculum_steps must be an integer >= 0"),
        ({"focus_lo": [0.2]}, "sampler focus needs both focus_lo and focus_hi"),
        ({"focus_fraction": 0.5}, "sampler.focus_fraction 0.5 needs a focus box"),
        ({"band_fraction": 1.0}, r"sampler.band_fraction must be in \[0, 1\)"),
        ({"band_pool": 0}, "sampler.band_pool must be an integer >= 1"),
    ],
)
def test_sampler_options_reject_bad_settings(kwargs, match):
    with pytest.raises(ValueError, match=match):
        SamplerOptions(**{"batch_size": 4, **kwargs})


def test_focus_share_lies_in_its_box_and_leaves_the_rest_uniform():
    base = {"batch_size": 400, "curriculum_steps": 0, "seed": 3}
    plain = CollocationSampler([-2.0, -1.0], [2.0, 1.0], 1.0, SamplerOptions(**base), band_level=0.0)
    focus = SamplerOptions(**base, focus_lo=[-0.5, 0.0], focus_hi=[0.5, 0.25], focus_fraction=0.25)
    focused = CollocationSampler([-2.0, -1.0], [2.0, 1.0], 1.0, focus, band_level=0.0)
    x, t = focused.sample(4)
    x0, t0 = plain.sample(4)
    assert x.shape == (400, 2) and focused.focus_count == 100
    inner = x[300:]
    assert (inner[:, 0].abs() <= 0.5).all() and (inner[:, 1] >= 0).all() and (inner[:, 1] <= 0.25).all()
    assert float(inner[:, 0].std()) == pytest.approx(1 / 3**0.5 * 0.5, rel=0.2)  # uniform on [-0.5, 0.5]
    assert torch.equal(x[:300], x0[:300]) and torch.equal(t, t0)  # the uniform share is the plain sampler's
    assert torch.equal(focused.sample(4)[0], x)


def test_select_band_keeps_the_values_closest_to_the_level():
    values = torch.tensor([0.3, -0.05, 2.0, 0.1, -0.1, 0.1, 0.5])
    keep = select_band(values, 0.1, 3)
    assert keep.tolist() == [1, 3, 5]
    brute = sorted(range(7), key=lambda i: (abs(float(values[i]) - 0.1), i))[:3]
    assert sorted(brute) == keep.tolist()
    with pytest.raises(ValueError, match="cannot select 8 of 7"):
        select_band(values, 0.0, 8)


def test_band_share_concentrates_near_the_level_and_is_stateless():
    sampler = {"batch_size": 256, "curriculum_steps": 0, "band_fraction": 0.5, "band_pool": 8, "band_level": 0.2}
    module = ValueFunctionModule(problem=CART_CFG, value="reach_1", model={"width": 16, "depth": 2},
                                 sampler=sampler)
    states, tau = module.collocation_points(7)
    assert states.shape == (256, 1) and tau.shape == (256,)
    with torch.no_grad():
        gap = (module.net(states, tau) - 0.2).abs()
        pool_x, pool_tau = module.sampler.band_candidates(7)
        pool_gap = (module.net(pool_x, pool_tau) - 0.2).abs()
    band, uniform = gap[128:], gap[:128]
    # the band share is the 128 closest of 1024 candidates: none of the others is closer than its farthest
    assert int((pool_gap < band.max()).sum()) <= 128 and band.max() <= torch.sort(pool_gap).values[127] + 1e-6
    assert band.mean() < 0.5 * uniform.mean()
    again = module.collocation_points(7)
    assert torch.equal(again[0], states) and torch.equal(again[1], tau)
    assert not torch.equal(module.collocation_points(7, rank=1)[0], states)


def test_soft_boundary_pretraining_fits_the_terminal_condition():
    module = ValueFunctionModule(
        problem=CART_CFG,
        value="reach_1",
        model={"width": 32, "depth": 2, "first_omega_0": 10.0},
        value_settings={"boundary": "soft"},
        sampler={"batch_size": 256, "pretrain_steps": 150, "curriculum_steps": 10},
        optim={"lr": 1e-3},
    )
    x = torch.linspace(-2, 2, 101).unsqueeze(-1)
    zero = torch.zeros(101)
    with torch.no_grad():
        start = (module.net(x, zero) - module.spec.terminal(x)).abs().max()
    trainer = L.Trainer(max_steps=150, accelerator="cpu", logger=False, enable_checkpointing=False,
                        enable_progress_bar=False, enable_model_summary=False, inference_mode=False,
                        limit_val_batches=0)
    trainer.fit(module)
    with torch.no_grad():
        end = (module.net(x, zero) - module.spec.terminal(x)).abs().max()
    assert end < 0.2 * start
    with pytest.raises(ValueError, match="boundary=soft"):
        ValueFunctionModule(problem=CART_CFG, value="reach_1", sampler={"batch_size": 8, "pretrain_steps": 5})


def _train(module: ValueFunctionModule, steps: int) -> None:
    trainer = L.Trainer(max_steps=steps, accelerator="cpu", logger=False, enable_checkpointing=False,
                        enable_progress_bar=False, enable_model_summary=False, inference_mode=False,
                        limit_val_batches=0)
    trainer.fit(module)


def test_short_rclvf_training_agrees_with_the_grid():
    """The cart's R-CLVF (gamma 0.5, a = 0, cap 2.2) from a 32 x 2 SIREN after 400 steps against the
    grid's (201 nodes, high accuracy) on ``0.7 <= |x| <= 0.9``, where it departs from ``h = |x|`` (the
    closed form ``K (1 - |x|)^-gamma``), so the exact terminal condition alone does not fit it.

    Thresholds from a known-good run (seed 0, torch 2.13 CPU): the untrained network has mean squared
    error 0.074 and max error 0.62 there, the trained one 0.0034 and 0.18; the test asks for under 0.01
    and 0.35 (about 3x and 2x the trained values, far below the untrained ones) after training, and for
    the untrained network to miss them (so the bounds mean something)."""
    torch.manual_seed(0)
    problem = dataclasses.replace(load_problem("cart1d", {"shape": [201]}), rclvf_offset=0.0)
    gvf = solve_value(problem, "rclvf", SolverSettings(accuracy="high", divergence_cap=2.2, convergence_tol=1e-3))
    z = problem.grid.axis(0).abs()
    mask = (z >= 0.7) & (z <= 0.9)
    reference = reference_from_value_function(gvf, problem.grid, [0.0], level=0.75, mask=mask, name="rclvf")
    module = ValueFunctionModule(
        problem=CART_CFG, value="rclvf",
        model={"width": 32, "depth": 2, "first_omega_0": 10.0},
        value_settings={"horizon": 2.0, "rclvf_offset": 0.0, "divergence_cap": 2.2},
        sampler={"batch_size": 256, "curriculum_steps": 100, "seed": 0, "focus_lo": [-0.95], "focus_hi": [0.95],
                 "focus_fraction": 0.75},
        optim={"lr": 1e-3, "lr_final": 1e-4}, loss={"norm": "l1"},
    )
    before = compare_on_reference(module.value_function(), reference).summary()
    _train(module, 400)
    after = compare_on_reference(module.value_function(), reference).summary()
    assert before["mse"] > 0.05, before
    assert after["mse"] < 0.01 and after["max_abs_error"] < 0.35, after


def test_short_avoid_forever_training_agrees_with_the_grid():
    """Problem 1's avoid-forever value from a 32 x 2 SIREN trained 400 steps over 1.5 s of time-to-go,
    against the grid's converged value (41^2, high accuracy) on the nodes where it exceeds the obstacle
    function ``c`` by over 0.05 (195 nodes: the states whose motion carries them towards the obstacle),
    where the exact terminal condition ``V = c`` alone does not fit it.

    Thresholds from a known-good run (seed 0, torch 2.13 CPU): the untrained network has mean squared
    error 0.109 and max error 0.71 there, the trained one 0.021 and 0.43; the test asks for under 0.05
    and 0.6 after training and for the untrained network to miss the first (above 0.08)."""
    torch.manual_seed(0)
    with (config_dir() / "problem" / "paper_di1.yaml").open() as fh:
        cfg = {**yaml.safe_load(fh), "grid": {"lo": [-2.0, -2.0], "hi": [2.0, 2.0], "shape": [41, 41]}}
    problem = Problem.from_config(cfg)
    gvf = solve_value(problem, "avoid_forever", SolverSettings(accuracy="high", convergence_tol=1e-3))
    c = problem.forever_obstacle.obstacle_function(problem.grid.states())
    mask = gvf.values[0] - c > 0.05
    reference = reference_from_value_function(gvf, problem.grid, [0.0], mask=mask, name="avoid_forever")
    module = ValueFunctionModule(
        problem=cfg, value="avoid_forever",
        model={"width": 32, "depth": 2, "first_omega_0": 10.0},
        value_settings={"horizon": 1.5},
        sampler={"batch_size": 256, "curriculum_steps": 100, "seed": 0},
        optim={"lr": 1e-3, "lr_final": 1e-4},
    )
    before = compare_on_reference(module.value_function(), reference).summary()
    _train(module, 400)
    after = compare_on_reference(module.value_function(), reference).summary()
    assert int(mask.sum()) > 100 and before["mse"] > 0.08, before
    assert after["mse"] < 0.05 and after["max_abs_error"] < 0.6, after
