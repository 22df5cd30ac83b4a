"""The Python front door (``import neural_ras as nr``): a system written from scratch and its task defined in
Python give the RAS set of the same problem loaded from its shipped YAML; the front door's run is the
library's (Algorithm 1, then the gate in robust mode) and the command line's; figures and comparisons work."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from torch import Tensor

import neural_ras as nr
from neural_ras.certification import falsification_gate
from neural_ras.ground_truth import compute_problem_values
from neural_ras.propagation import propagate
from neural_ras.propagation.modes import RobustMode

CART = nr.SolverSettings()  # the cart's R-CLVF offset pass needs WENO5's low dissipation on 101 nodes


class MyCart(nr.ControlAffineDynamics):
    """``x' = x + u + d`` written by a user: the disturbed cart, from its definition."""

    def __init__(self) -> None:
        super().__init__(1, [-1.0], [1.0], [-0.3], [0.3])

    def drift(self, states: Tensor) -> Tensor:
        return states.clone()

    def control_matrix(self, states: Tensor) -> Tensor:
        return torch.ones(*states.shape, 1, dtype=states.dtype)

    def disturbance_matrix(self, states: Tensor) -> Tensor:
        return torch.ones(*states.shape, 1, dtype=states.dtype)


def _defined() -> nr.Problem:
    """``conf/problem/cart1d_disturbed.yaml``'s task, in Python."""
    return nr.define_problem(
        MyCart(), name="cart1d_disturbed", grid={"lo": [-2.0], "hi": [2.0], "shape": [101]},
        targets=[nr.Ball((0.3,), 0.15), {"type": "ball", "center": [-0.2], "radius": 0.15}],
        reach_times=[0.0, 0.5, 1.5], poi=[0.0], gamma=0.5, hat_gamma=0.3, finish_horizon=2.0,
    )


@pytest.fixture(scope="module")
def defined_run():
    problem = _defined()
    values = nr.solve(problem, solver=CART)
    return problem, values, nr.ras_set(problem, values)


def test_a_system_defined_in_python_gives_the_shipped_problem_s_ras_set(defined_run):
    problem, values, run = defined_run
    assert list(values) == RobustMode(problem).value_names()  # a disturbance input: robust mode's values
    shipped = nr.load_problem("cart1d_disturbed", grid={"shape": [101]})
    theirs = nr.ras_set(shipped, nr.solve(shipped, solver=CART))
    assert run.result.mode.name == theirs.result.mode.name == "robust"
    assert int(run.result.accepted.sum()) > 0 and bool((~run.result.accepted).any())
    assert torch.equal(run.result.accepted, theirs.result.accepted)
    assert torch.equal(run.result.reasons, theirs.result.reasons)
    for name in values:
        assert torch.equal(values[name].values, theirs.values[name].values), name


def test_the_front_door_s_run_is_algorithm_1_then_the_gate(defined_run):
    problem, values, run = defined_run
    states = problem.candidate_grid().states(dtype=torch.float64).reshape(-1, 1)
    plain = propagate(problem, values, states)
    gated, report = falsification_gate(problem, values, plain)
    assert torch.equal(run.result.accepted, gated.accepted) and torch.equal(run.result.reasons, gated.reasons)
    assert run.gate.adversaries == report.adversaries and run.gate.scenario.runs == report.scenario.runs
    certificate = run.certificate()
    assert certificate["passed"][0] == RobustMode.guarantee and certificate["scenario"].startswith("0 failures")
    ungated = nr.ras_set(problem, values, gate=False)
    assert ungated.gate is None and ungated.certificate() is None and torch.equal(ungated.result.accepted,
                                                                                  plain.accepted)


def test_the_front_door_agrees_with_the_command_line(tmp_path):
    problem = nr.load_problem("paper_di1", grid={"shape": [41, 41]})
    run = nr.ras_set(problem, nr.solve(problem, folder=tmp_path / "grid"), candidates=[21, 21])
    assert run.result.mode.name == "paper" and run.gate is None  # no disturbance input: paper mode, no gate
    assert sorted(p.stem for p in (tmp_path / "grid").glob("*.npz")) == ["avoid_forever", "rclvf", "reach_1"]
    cmd = [sys.executable, "-m", "neural_ras.cli.ras", "problem=paper_di1", "grid.shape=[41,41]",
           "candidates.shape=[21,21]", f"grid_dir={tmp_path / 'grid'}", f"output_dir={tmp_path / 'ras'}",
           "plot=false"]
    done = subprocess.run(cmd, capture_output=True, text=True, cwd=tmp_path)
    assert done.returncode == 0, done.stderr[-3000:]
    with np.load(tmp_path / "ras" / "ras.npz") as data:
        assert np.array_equal(data["accepted"], run.result.accepted.numpy())
    report = json.loads((tmp_path / "ras" / "report.json").read_text())
    assert report["accepted"] == int(run.result.accepted.sum()) > 0


def test_figures_and_comparisons(defined_run, tmp_path):
    problem, values, run = defined_run
    nr.ras_figure(problem, run).savefig(tmp_path / "ras.png")
    assert (tmp_path / "ras.png").stat().st_size > 0
    finer = compute_problem_values(problem, nr.SolverSettings(accuracy="high"), names=["rclvf"])["rclvf"]
    report = nr.compare(finer, values["rclvf"], problem)
    assert 0.9 < report.summary()["iou"] <= 1.0  # two accuracies of one R-CLVF agree on I_M
    assert nr.compare(values["rclvf"], values["rclvf"], problem).summary()["iou"] == 1.0
    on_states = nr.ras_set(problem, values, candidates=torch.tensor([[0.25], [1.9]], dtype=torch.float64))
    with pytest.raises(ValueError, match="a figure needs candidates=<Grid or shape>"):
        nr.ras_figure(problem, on_states)


def test_the_front_door_loads_lazily_and_refuses_unknown_names():
    code = "import sys, neural_ras; assert 'neural_ras.api' not in sys.modules; neural_ras.solve; " \
           "assert 'neural_ras.api' in sys.modules"
    assert subprocess.run([sys.executable, "-c", code], capture_output=True).returncode == 0
    with pytest.raises(AttributeError, match="no attribute 'solver'"):
        nr.solver  # noqa: B018
    assert Path(nr.__file__).name == "__init__.py"
    from neural_ras import api

    assert sorted(nr.FRONT_DOOR) == sorted(api.__all__)
