"""Re-simulation of accepted states under other disturbance realisations: without a disturbance the
re-runs repeat the run; with one, every realisation policy really moves the trajectories and the
re-runs fail rarely."""

import dataclasses

import torch
from coarse_values import coarse_values
from test_propagation import cart_problem, cart_values

from neural_ras.acs import ACSSettings
from neural_ras.certification import robustness_reruns
from neural_ras.domain import Grid
from neural_ras.propagation import PropagationSettings, propagate

DT = torch.float64


def test_no_disturbance_means_no_failure():
    """A determinism check: without a disturbance input every re-run is the original run."""
    problem, values = cart_problem(), cart_values()
    states = torch.linspace(-0.9, 0.9, 37, dtype=DT).unsqueeze(-1)
    settings = PropagationSettings(stabilize_budget=2.0)
    accepted = states[propagate(problem, values, states, settings=settings).accepted]
    assert accepted.shape[0] > 10
    report = robustness_reruns(problem, values, accepted, settings=settings, seeds=range(3))
    summary = report.to_json()
    assert summary["failed_in_any_run"] == 0
    assert len(summary["runs"]) == 6 and all(run["failed"] == 0 for run in summary["runs"])


def disturbed_problem1():
    """Problem 1's sets with ``|d| <= 0.1`` on ``x1'`` and ``a = 0.3`` on 41^2 (medium accuracy)."""
    return coarse_values("paper_di1", (41, 41), "medium", rclvf_offset=0.3, disturbance_bound=0.1)


def test_disturbed_double_integrator_reports_failures_with_reasons():
    problem, values = disturbed_problem1()
    states = Grid(problem.grid.lo, problem.grid.hi, (21, 21)).states().reshape(-1, 2)
    settings = PropagationSettings(mode="paper", delta=0.01, substeps=2, sampling="uniform", disturbance="worst_case",
                                   acs=ACSSettings(), stabilize_budget=10.0)
    first = propagate(problem, values, states, settings=settings)
    accepted = states[first.accepted]
    assert accepted.shape[0] > 20
    report = robustness_reruns(problem, values, accepted, settings=settings, seeds=range(2))
    summary = report.to_json()
    assert summary["states"] == accepted.shape[0]
    assert [run["policy"] for run in summary["runs"]] == ["uniform", "uniform", "bang_bang", "bang_bang"]
    for run in summary["runs"]:
        assert run["failed"] == sum(run["reasons"].values())
        assert run["failed"] <= 0.2 * accepted.shape[0], "robust ACS: few failures under other disturbances"
    assert summary["failed_in_any_run"] == int(report.failed_any.sum())


def test_each_disturbance_policy_moves_the_trajectories():
    """The same accepted states and control seed under the four realisation policies: the realised
    disturbances are what each policy says (the ACS's worst case ``d*`` on the box corners, bang-bang
    corners of both signs, uniform draws inside the box, zeros), and every disturbed trajectory departs
    from the undisturbed one, so the robustness re-runs are not repeats of one run."""
    problem, values = disturbed_problem1()
    base = PropagationSettings(mode="paper", delta=0.01, substeps=2, sampling="uniform", disturbance="worst_case",
                               stabilize_budget=10.0, seed=0, disturbance_seed=1)
    states = torch.tensor([[-1.0, 1.0], [0.8, -0.4], [-0.3, 0.3], [0.6, -0.8]], dtype=DT)
    runs = {}
    for policy in ("worst_case", "bang_bang", "uniform", "zero"):
        settings = dataclasses.replace(base, disturbance=policy)
        result = propagate(problem, values, states, settings=settings, track={f"s{k}": states[k] for k in range(4)})
        assert bool(result.accepted.all()), (policy, result.reason_counts())
        runs[policy] = list(result.trajectories.values())
    for k in range(4):
        d = {policy: runs[policy][k].disturbances[:, 0] for policy in runs}
        assert all(v.numel() == 100 for v in d.values()), "accepted at target 1's deadline, after 100 steps"
        assert bool((d["worst_case"].abs() == 0.1).all()) and bool((d["bang_bang"].abs() == 0.1).all())
        assert bool((d["bang_bang"] > 0).any() and (d["bang_bang"] < 0).any())
        assert bool((d["uniform"].abs() < 0.1).all()) and float(d["uniform"].std()) > 0.03
        assert bool((d["zero"] == 0).all())
        nominal = runs["zero"][k].states
        for policy in ("worst_case", "bang_bang", "uniform"):
            disturbed = runs[policy][k].states
            n = min(disturbed.shape[0], nominal.shape[0])
            assert float((disturbed[:n] - nominal[:n]).abs().max()) > 1e-3, (policy, states[k].tolist())
