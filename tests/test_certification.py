"""The grid cross-check of neural RAS sets: exact agreement with identical values, removals of
deliberately wrong "networks" (wrapped grid values) checked state by state against independent
computations, the report's fields, bad inputs."""

import math

import pytest
import torch

from neural_ras.certification import (
    GRID_REASONS,
    CertificationSettings,
    certify,
    grid_checks,
    set_overlap,
)
from neural_ras.grid.grid import Grid
from neural_ras.grid.solver import SolverSettings, compute_problem_values
from neural_ras.problem import Problem
from neural_ras.propagation import PropagationSettings, Reason, compute_im_level, propagate

SETTINGS = PropagationSettings(stabilize_budget=4.0, sampling="center")


def si_problem() -> Problem:
    """2-D single integrator: reach a ball reaching past I_M within [0, 1], avoid a disc forever, stabilize to 0."""
    return Problem.from_config(
        {
            "name": "si2_cert",
            "dynamics": {"system": "single_integrator", "params": {"dim": 2}},
            "targets": [{"type": "ball", "center": [0.0, -0.8], "radius": 0.8}],
            "reach_times": [0.0, 1.0],
            "forever_obstacle": {"type": "ball", "center": [0.0, 1.2], "radius": 0.4},
            "poi": [0.0, 0.0],
            "gamma": 0.2,
            "hat_gamma": 0.1,
            "grid": {"lo": [-2.0, -2.0], "hi": [2.0, 2.0], "shape": [41, 41]},
            "frame_dt": 0.05,
        }
    )


@pytest.fixture(scope="module")
def setup():
    problem = si_problem()
    values = compute_problem_values(problem, SolverSettings(accuracy="medium"))
    states = Grid(problem.grid.lo, problem.grid.hi, (15, 15)).states().reshape(-1, 2)
    grid_run = propagate(problem, values, states, SETTINGS)
    return problem, values, states, grid_run


class Shifted:
    """A value function plus a constant (a "network" biased everywhere, its zero level set moved)."""

    def __init__(self, vf, shift: float):
        self.vf, self.shift = vf, shift
        self.kind, self.horizon, self.meta = vf.kind, vf.horizon, vf.meta

    def value(self, states, t):
        return self.vf.value(states, t) + self.shift

    def gradients(self, states, t):
        return self.vf.gradients(states, t)

    def evaluate(self, states, t):
        values, grad, dvdt = self.vf.evaluate(states, t)
        return values + self.shift, grad, dvdt


class Squashed:
    """``V(x1, f x2)`` for ``x2 < 0``: the same obstacle-side values, a sublevel set stretched 1/f away from it."""

    def __init__(self, vf, factor: float):
        self.vf, self.factor = vf, factor
        self.kind, self.horizon, self.meta = vf.kind, vf.horizon, vf.meta

    def _scale(self, states):
        one = torch.ones_like(states[:, 1])
        return torch.stack([one, torch.where(states[:, 1] < 0, self.factor * one, one)], -1)

    def value(self, states, t):
        return self.vf.value(states * self._scale(states), t)

    def gradients(self, states, t):
        m = self._scale(states)
        grad, dvdt = self.vf.gradients(states * m, t)
        return grad * m, dvdt

    def evaluate(self, states, t):
        m = self._scale(states)
        values, grad, dvdt = self.vf.evaluate(states * m, t)
        return values, grad * m, dvdt


def tolerance(vf, states, t, cells=1.0, abs_tol=1e-6):
    grad, _ = vf.gradients(states, t)
    return cells * (grad.abs() * torch.tensor(vf.grid.spacings, dtype=grad.dtype)).sum(-1) + abs_tol


def test_identical_values_change_nothing(setup):
    problem, values, states, grid_run = setup
    out = certify(problem, values, values, states, SETTINGS, grid_result=grid_run)
    report = out.report
    assert torch.equal(out.result.accepted, grid_run.accepted)
    assert torch.equal(out.neural_accepted, grid_run.accepted)
    assert torch.equal(out.result.reasons, grid_run.reasons)
    assert report.certified == report.neural_accepted == report.grid_only_accepted == int(grid_run.accepted.sum()) > 0
    assert report.grid_removed == 0 and report.iou == 1.0 and report.only_certified == report.only_grid == 0
    assert report.grid_im_level == pytest.approx(report.neural_im_level)
    data = report.to_json()
    assert set(data["grid_removed_reasons"]) == {r.name for r in GRID_REASONS}
    assert data["settings"] == CertificationSettings().to_dict()


def test_reach_check_at_the_start_matches_an_independent_evaluation(setup):
    problem, values, states, _ = setup
    wrong = {**values, "reach_1": Shifted(values["reach_1"], -0.3)}
    raw = propagate(problem, wrong, states, SETTINGS, checks=grid_checks(problem, values))
    at_start = (raw.reasons == int(Reason.GRID_REACH)) & (raw.removal_times == 0)
    vf = values["reach_1"]
    expected = ~(vf.value(states, -1.0) <= tolerance(vf, states, -1.0))
    assert torch.equal(at_start, expected)
    assert int(expected.sum()) > 0


def test_biased_reach_network_loses_the_states_it_misleads(setup):
    problem, values, states, grid_run = setup
    wrong = {**values, "reach_1": Shifted(values["reach_1"], -0.3)}
    out = certify(problem, wrong, values, states, SETTINGS, grid_result=grid_run)
    assert out.report.grid_check_removals["GRID_REACH"] > 0
    # whatever is certified, the grid accepts as well here (the wrong net only adds optimism)
    assert not bool((out.result.accepted & ~grid_run.accepted).any())
    assert bool((out.result.accepted <= out.neural_accepted).all())


def test_wrong_rclvf_is_caught_at_acceptance(setup):
    problem, values, states, grid_run = setup
    wrong = {**values, "rclvf": Squashed(values["rclvf"], 0.5)}
    out = certify(problem, wrong, values, states, SETTINGS, grid_result=grid_run)
    report = out.report
    removed = out.result.reasons == int(Reason.GRID_STABILIZE)
    assert report.grid_removed == int(removed.sum()) == report.grid_removed_reasons["GRID_STABILIZE"] > 0
    assert bool(out.neural_accepted[removed].all()) and not bool(out.result.accepted[removed].any())
    assert report.neural_accepted == report.certified + report.grid_removed
    assert report.certified == int(out.result.accepted.sum())
    overlap = set_overlap(out.result.accepted, grid_run.accepted)
    assert report.iou == pytest.approx(overlap["iou"]) and report.only_grid == overlap["only_b"]

    # per state, by hand: the removed ones end where the neural I_M holds them but the grid's does not
    grid_level = compute_im_level(problem, values["rclvf"], 2)
    neural_level = compute_im_level(problem, wrong["rclvf"], 2)
    rclvf = values["rclvf"]
    for row in removed.nonzero().flatten()[:3].tolist():
        tracked = propagate(problem, wrong, states[row : row + 1], SETTINGS, track={"s": states[row]})
        end = tracked.trajectories["s"].states[-1:]
        assert tracked.trajectories["s"].reason == Reason.ACCEPTED
        assert float(wrong["rclvf"].value(end, 0.0)) < neural_level
        assert float(rclvf.value(end, 0.0)) >= grid_level + float(tolerance(rclvf, end, 0.0))

    # the certified ones: every point of the trajectory passes every grid check, the end lies in the grid I_M
    delta = problem.frame_dt
    for row in out.result.accepted.nonzero().flatten()[:3].tolist():
        checked = propagate(problem, wrong, states[row : row + 1], SETTINGS, track={"s": states[row]})
        path = checked.trajectories["s"].states
        for k, x in enumerate(path):
            x = x.reshape(1, -1)
            if k * delta <= 1.0 + 1e-9:
                t = k * delta - 1.0
                assert float(values["reach_1"].value(x, t)) <= float(tolerance(values["reach_1"], x, t))
            avoid = values["avoid_forever"]
            assert float(avoid.value(x, 0.0)) <= float(tolerance(avoid, x, 0.0))
        end = path[-1:]
        assert float(rclvf.value(end, 0.0)) < grid_level + float(tolerance(rclvf, end, 0.0))


def test_given_neural_result_equals_the_rerun(setup):
    problem, values, states, _ = setup
    wrong = {**values, "rclvf": Squashed(values["rclvf"], 0.5)}
    alone = propagate(problem, wrong, states, SETTINGS)
    a = certify(problem, wrong, values, states, SETTINGS)
    b = certify(problem, wrong, values, states, SETTINGS, neural_result=alone)
    assert torch.equal(a.neural_accepted, alone.accepted) and torch.equal(b.neural_accepted, alone.accepted)
    assert torch.equal(a.result.reasons, b.result.reasons)
    assert a.report.to_json() == b.report.to_json()
    with pytest.raises(ValueError, match="other candidate states"):
        certify(problem, wrong, values, states[:5], SETTINGS, neural_result=alone)


def test_strict_tolerance_removes_at_least_as_much(setup):
    problem, values, states, grid_run = setup
    loose = certify(problem, values, values, states, SETTINGS, CertificationSettings(cells=2.0))
    strict = certify(problem, values, values, states, SETTINGS, CertificationSettings(cells=0.0, abs_tol=0.0))
    assert bool((strict.result.accepted <= loose.result.accepted).all())
    assert bool((loose.result.accepted <= grid_run.accepted).all())


def test_set_overlap_closed_form():
    a = torch.tensor([1, 1, 0, 0, 1], dtype=torch.bool)
    b = torch.tensor([1, 0, 1, 0, 1], dtype=torch.bool)
    assert set_overlap(a, b) == {"iou": 0.5, "only_a": 1, "only_b": 1, "both": 2}
    empty = torch.zeros(3, dtype=torch.bool)
    assert set_overlap(empty, empty)["iou"] == 1.0
    with pytest.raises(ValueError, match="cannot be compared"):
        set_overlap(a, empty)


@pytest.mark.parametrize(
    "kwargs, match",
    [({"cells": -1.0}, "cells"), ({"abs_tol": math.nan}, "abs_tol"), ({"im_refine": 0}, "im_refine")],
)
def test_settings_validation(kwargs, match):
    with pytest.raises(ValueError, match=match):
        CertificationSettings(**kwargs)


def test_settings_from_config_rejects_unknown_keys():
    assert CertificationSettings.from_config({"cells": 0.5}).cells == 0.5
    with pytest.raises(ValueError, match="unknown certification settings"):
        CertificationSettings.from_config({"cell": 0.5})


def test_grid_checks_need_every_grid_value(setup):
    problem, values, _, _ = setup
    with pytest.raises(ValueError, match="missing"):
        grid_checks(problem, {k: v for k, v in values.items() if k != "rclvf"})
    with pytest.raises(ValueError, match="GridValueFunction"):
        grid_checks(problem, {**values, "reach_1": Shifted(values["reach_1"], 0.0)})
