"""Re-simulation of accepted states under other disturbance realisations."""

import torch
from test_propagation import cart_problem, cart_values

from neural_ras.acs import ACSSettings
from neural_ras.certification import check_robustness
from neural_ras.dynamics import DoubleIntegrator
from neural_ras.grid.settings import SolverSettings
from neural_ras.ground_truth import compute_problem_values
from neural_ras.problem import load_problem
from neural_ras.propagation import PropagationSettings, propagate

DT = torch.float64


def test_no_disturbance_means_no_failure():
    problem, values = cart_problem(), cart_values()
    states = torch.linspace(-0.9, 0.9, 37, dtype=DT).unsqueeze(-1)
    settings = PropagationSettings(stabilize_budget=2.0)
    accepted = states[propagate(problem, values, states, settings=settings).accepted]
    assert accepted.shape[0] > 10
    report = check_robustness(problem, values, accepted, settings=settings, seeds=range(3))
    summary = report.to_json()
    assert summary["failed_in_any_run"] == 0
    assert len(summary["runs"]) == 6 and all(run["failed"] == 0 for run in summary["runs"])


def test_disturbed_double_integrator_reports_failures_with_reasons():
    problem = load_problem("paper_di1", {"shape": [41, 41]})
    disturbed = {"dynamics": DoubleIntegrator(disturbance_bound=0.1), "rclvf_offset": 0.3}
    problem = type(problem)(**{**problem.__dict__, **disturbed})
    values = compute_problem_values(problem, SolverSettings(accuracy="medium"))
    states = problem.candidate_grid().states().reshape(-1, 2)
    settings = PropagationSettings(mode="paper", acs=ACSSettings(), stabilize_budget=10.0)
    first = propagate(problem, values, states, settings=settings)
    accepted = states[first.accepted]
    assert accepted.shape[0] > 20
    report = check_robustness(problem, values, accepted, settings=settings, seeds=range(2))
    summary = report.to_json()
    assert summary["states"] == accepted.shape[0]
    assert [run["policy"] for run in summary["runs"]] == ["uniform", "uniform", "bang_bang", "bang_bang"]
    for run in summary["runs"]:
        assert run["failed"] == sum(run["reasons"].values())
        assert run["failed"] <= 0.2 * accepted.shape[0], "robust ACS: few failures under other disturbances"
    assert summary["failed_in_any_run"] == int(report.failed_any.sum())
