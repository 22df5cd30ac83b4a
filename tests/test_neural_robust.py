"""Robust mode with networks on the disturbed 1D cart: chained values trained on a target given by another
value function (a grid file or a trained run), and ``neural-ras-ras source=neural`` running the robust
pipeline (grid checks of the chained values, the falsification gate, the controller handed out).

``cart1d_disturbed`` (see tests/test_robust_mode.py for the closed forms): ``chain_2`` is target 2's
deadline set over its one-second window, ``[(a + c) e^-1 - c, (b - c) e^-1 + c]`` with ``[a, b] =
[-0.35, -0.05]`` and ``c = 0.9 - 0.3`` (the control reserve of 0.1 against the disturbance bound).
"""

from __future__ import annotations

import json
import logging
import math

import lightning as L
import numpy as np
import pytest
import torch
from closed_loop import rollout_fails
from hydra import compose, initialize_config_dir
from train_configs import compose_train

from neural_ras.chaining import finish_level, target_field
from neural_ras.configs import config_dir
from neural_ras.controller import ACSController
from neural_ras.grid.settings import SolverSettings
from neural_ras.ground_truth import solve_value
from neural_ras.neural.module import ValueFunctionModule
from neural_ras.neural.residuals import make_chained_terminal
from neural_ras.neural.runs import load_value_function
from neural_ras.problem import load_problem
from neural_ras.propagation import PropagationSettings
from neural_ras.propagation.modes import PaperMode, RobustMode
from neural_ras.workflows.ras import _neural_mode, run_ras
from neural_ras.workflows.train import train

SHAPE = 101
H = 4.0 / (SHAPE - 1)
C_CHAINED = 0.9 - 0.3
CHAIN_2 = ((-0.35 + C_CHAINED) * math.exp(-1.0) - C_CHAINED, (-0.05 - C_CHAINED) * math.exp(-1.0) + C_CHAINED)
ROBUST = ("rclvf", "finish", "chain_2", "chain_1")
SMALL_NET = {"width": 32, "depth": 2, "first_omega_0": 10.0}

pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def cart(tmp_path_factory):
    """The cart's robust grid values on 101 nodes, also saved as a grid folder."""
    problem = load_problem("cart1d_disturbed", {"shape": [SHAPE]})
    folder = tmp_path_factory.mktemp("grid")
    values = {}
    with torch.inference_mode(False):
        for name in ROBUST:
            values[name] = solve_value(problem, name, SolverSettings(), dependencies=values)
            values[name].save(folder / f"{name}.npz")
    return problem, values, folder


class EvaluatedOnly:
    """A value function seen only through :meth:`evaluate` (as a network is): no node data to read."""

    def __init__(self, inner) -> None:
        self.inner, self.kind, self.horizon, self.meta = inner, inner.kind, inner.horizon, inner.meta

    def evaluate(self, states, t):
        return self.inner.evaluate(states, t)

    def value(self, states, t):
        return self.inner.value(states, t)


@pytest.mark.parametrize(("name", "source"), [("chain_1", "chain_2"), ("finish", "rclvf")])
def test_a_target_from_any_value_function_is_the_grid_solvers_target(cart, name, source):
    """The field a network is trained on, from a value read only through ``evaluate``, equals the one the
    grid solver chains with (its stored node gradients): two computations of one target."""
    problem, values, _ = cart
    from_nodes = target_field(problem, name, values[source], 1.0)
    evaluated = target_field(problem, name, EvaluatedOnly(values[source]), 1.0)
    assert torch.allclose(evaluated.values, from_nodes.values, atol=1e-9, rtol=0)
    assert evaluated.im_level == from_nodes.im_level
    assert (from_nodes.im_level is None) == (name == "chain_1")


def test_the_chained_terminal_interpolates_its_field_and_is_differentiable(cart):
    """At the nodes the terminal is ``max(r_1, field, c)``; between two nodes where the field leads, its
    autograd gradient is the field's slope (what the residual's ``dl/dx`` uses)."""
    problem, values, _ = cart
    field = target_field(problem, "chain_1", values["chain_2"], 1.0).values
    terminal = make_chained_terminal(problem, "chain_1", field, None)
    nodes = problem.grid.states(torch.float64).reshape(-1, 1)
    expected = torch.maximum(torch.maximum(problem.targets[0].target_function(nodes), field),
                             problem.robust_obstacle_function(nodes))
    assert torch.allclose(terminal(nodes), expected, atol=1e-12, rtol=0)
    own, obstacle = problem.targets[0].target_function(nodes), problem.robust_obstacle_function(nodes)
    leads = (field > own + 0.05) & (obstacle < -0.05)
    i = int(leads.nonzero()[len(leads.nonzero()) // 2])
    assert bool(leads[i + 1])
    x = (nodes[i] + 0.3 * H).reshape(1, 1).requires_grad_(True)
    (grad,) = torch.autograd.grad(terminal(x).sum(), x)
    assert float(grad) == pytest.approx(float(field[i + 1] - field[i]) / H, rel=1e-9)


def _train_chain_2(problem_cfg, target, steps: int) -> ValueFunctionModule:
    torch.manual_seed(0)
    module = ValueFunctionModule(
        problem=problem_cfg, value="chain_2", model=SMALL_NET,
        sampler={"batch_size": 512, "curriculum_steps": steps // 3, "seed": 0},
        optim={"lr": 1e-3, "lr_final": 1e-4}, target_field=target,
    )
    trainer = L.Trainer(max_steps=steps, accelerator="cpu", logger=False, enable_checkpointing=False,
                        enable_progress_bar=False, enable_model_summary=False, inference_mode=False,
                        limit_val_batches=0)
    trainer.fit(module)
    return module


def test_a_trained_chain_value_meets_its_closed_form_deadline_set(cart):
    """``chain_2`` trained on the finish value's target (1500 steps of a 32 x 2 SIREN): its deadline set one
    second before the deadline lies within two cells of the closed form, inside it (a conservative
    margin), as the grid value's does; and it held ``1 - control_reserve`` of the control box."""
    problem, values, _ = cart
    cfg = compose_train(["problem=cart1d_disturbed", f"problem.grid.shape=[{SHAPE}]"])
    target = target_field(problem, "chain_2", values["finish"], 1.0)
    module = _train_chain_2(dict(cfg.problem), (target.values, target.im_level), 1500)
    assert module.dynamics.control_hi == pytest.approx((0.9,))
    x = problem.grid.states(torch.float64).reshape(-1, 1)
    good = x[module.value_function().value(x, -1.0) <= 0, 0]
    lo, hi = float(good.min()), float(good.max())
    assert CHAIN_2[0] - 1e-9 <= lo <= CHAIN_2[0] + 2 * H, (lo, CHAIN_2)
    assert CHAIN_2[1] - 2 * H <= hi <= CHAIN_2[1] + 1e-9, (hi, CHAIN_2)


def test_a_checkpoint_holds_the_chained_target(cart):
    """A module built without its target (as a checkpoint is opened) gets it back from the weights alone."""
    problem, values, _ = cart
    cfg = compose_train(["problem=cart1d_disturbed", f"problem.grid.shape=[{SHAPE}]"])
    target = target_field(problem, "finish", values["rclvf"], 1.0)
    common = {"problem": dict(cfg.problem), "value": "finish", "model": SMALL_NET, "sampler": {"batch_size": 8}}
    trained = ValueFunctionModule(**common, target_field=(target.values, target.im_level))
    opened = ValueFunctionModule(**common)
    opened.load_state_dict(trained.state_dict())
    x = torch.linspace(-1.9, 1.9, 57, dtype=torch.float64).unsqueeze(-1)
    assert torch.equal(opened.net.terminal(x), trained.net.terminal(x))
    assert opened.value_function().meta["im_level"] == pytest.approx(target.im_level)
    assert torch.equal(opened.value_function().value(x, -2.0), trained.value_function().value(x, -2.0))


QUICK = ["problem=cart1d_disturbed", f"problem.grid.shape=[{SHAPE}]", "logger=csv", "plot=false", "runtime.threads=1",
         "trainer.enable_progress_bar=false", "model.width=32", "model.depth=2", "model.first_omega_0=10.0",
         "sampler.batch_size=512", "optim.lr=1e-3", "optim.lr_final=1e-4"]


def test_values_neural_runs_the_robust_pipeline_and_hands_out_a_controller_that_holds(cart, tmp_path):
    """``neural-ras-train value=robust`` (each chained value trained on the target of the network trained
    before it: ``chained_to`` null), then ``neural-ras-ras source=neural``:
    ``ras.mode=auto`` is robust for those runs, every step is checked against the grid's chained values, the
    gate re-runs the set, and the controller rebuilt from the run folder meets both deadlines and enters
    I_M from every certified state under each of the gate's adversaries."""
    problem, _, grid_dir = cart
    runs = tmp_path / "runs"
    cfg = compose_train([*QUICK, "value=robust", "trainer.max_steps=500",
                         "sampler.curriculum_steps=150", "validation.reference=file", f"validation.path={grid_dir}",
                         f"output_dir={runs}", "+per_value.rclvf.horizon=4.0", "+per_value.rclvf.divergence_cap=2.5"])
    assert [r.name for r in train(cfg)] == list(ROBUST)
    rclvf = load_value_function(runs / "rclvf")
    assert load_value_function(runs / "finish").meta["im_level"] == pytest.approx(finish_level(problem, rclvf))
    assert (runs / "chain_1" / "config.yaml").read_text().count(f"chained_to: {runs}") == 1
    out = tmp_path / "ras"
    with initialize_config_dir(version_base="1.3", config_dir=str(config_dir())):
        ras_cfg = compose(config_name="ras", overrides=[
            "problem=cart1d_disturbed", f"grid.shape=[{SHAPE}]", "candidates.shape=[41]", "source=neural",
            f"runs={runs}", f"grid_dir={grid_dir}", f"output_dir={out}", "gate.scenario_runs=300", "plot=false"])
    run_ras(ras_cfg)
    report = json.loads((out / "report.json").read_text())
    assert report["mode"] == "robust" and report["source"] == "neural" and report["accepted"] > 0
    assert report["reasons"]["FALSIFIED"] == report["gate"]["falsified_states"]
    assert report["certification"]["grid_check_removals"]["GRID_REACH"] > 0
    with np.load(out / "ras.npz") as ras:
        states = torch.from_numpy(ras["states"][ras["accepted"]])
    controller = ACSController.from_ras_run(out)
    keys = controller.keys_for(states)
    for policy in report["gate"]["adversaries"]:
        failed = rollout_fails(controller, states, keys, policy)
        assert not bool(failed.any()), (policy, states[failed].tolist())


def test_auto_mode_with_networks_is_robust_only_where_the_robust_runs_exist(cart, tmp_path, caplog):
    problem, _, _ = cart
    for name in PaperMode(problem).value_names():
        (tmp_path / name).mkdir()
    with caplog.at_level(logging.WARNING, logger="neural_ras.ras"):
        assert _neural_mode(PropagationSettings(), "neural", problem, tmp_path).mode == "paper"
    assert "value=robust" in caplog.text
    for name in RobustMode(problem).value_names():
        (tmp_path / name).mkdir(exist_ok=True)
    assert _neural_mode(PropagationSettings(), "neural", problem, tmp_path).mode == "robust"
    assert _neural_mode(PropagationSettings(mode="paper"), "neural", problem, tmp_path).mode == "paper"


@pytest.mark.parametrize(
    ("overrides", "match"),
    [
        (["value=chain_1"], "set value_settings.chained_to"),
        (["value=chain_1", "value_settings.chained_to=/nonexistent"], "holds neither chain_2.npz"),
        (["value=chain_2", "validation.reference=solve", "value_settings.chained_to=GRID"],
         "validation.reference=solve: chain_2 is chained"),
        (["value=chain_2", "value_settings.one_sided=true", "value_settings.chained_to=GRID"],
         "holds its target at the deadline"),
        (["value=finish", "init=coarse_grid", "init.steps=3", "value_settings.chained_to=GRID"], "init=coarse_grid"),
        (["value=finish", "value_settings.chained_to=GRID", "value_settings.chain_margin_cells=-1"],
         "chain_margin_cells must be"),
    ],
)
def test_bad_chained_settings_fail_before_training(cart, tmp_path, overrides, match):
    _, _, grid_dir = cart
    overrides = [o.replace("GRID", str(grid_dir)) for o in overrides]
    cfg = compose_train([*QUICK, "validation.reference=none", f"output_dir={tmp_path / 'run'}", *overrides])
    with pytest.raises(ValueError, match=match):
        train(cfg)
    assert not (tmp_path / "run").exists()
