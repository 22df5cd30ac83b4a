"""The grid cross-check of neural RAS sets: exact agreement with identical values, removals of
deliberately wrong "networks" (wrapped grid values) checked state by state against independent
computations, both finish rules (the grid's I_M test never accepts a state outside the grid's I_M),
the neural stabilize rate, the certified robustness re-runs, the report's fields, bad inputs."""

import dataclasses
import math
from types import SimpleNamespace

import pytest
import torch

from neural_ras.acs import ACSSettings
from neural_ras.certification import (
    GRID_REASONS,
    CertificationSettings,
    GridFinishCheck,
    GridStabilizeCheck,
    certified_robustness_reruns,
    certified_run,
    certify,
    explain_rejections,
    grid_checks,
    neural_error_ratio,
    neural_margin,
    neural_problem,
    rclvf_at_network_offset,
    set_overlap,
)
from neural_ras.domain import Grid
from neural_ras.grid.settings import SolverSettings
from neural_ras.ground_truth import compute_problem_values, solve_value
from neural_ras.problem import Problem
from neural_ras.propagation import (
    EmptyIMError,
    PropagationSettings,
    RASStepper,
    Reason,
    compute_im_level,
    propagate,
)

SETTINGS = PropagationSettings(stabilize_budget=4.0, sampling="center")
NEURAL_FINISH = CertificationSettings(finish="neural")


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
    grid_run = propagate(problem, values, states, settings=SETTINGS)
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


class LowInObstacle:
    """The R-CLVF, but -1 inside the forever obstacle: its SRCIS meets the obstacle, so it has no ``I_M``
    (a network wrong only where no trajectory goes)."""

    def __init__(self, vf, problem: Problem):
        self.vf, self.obstacle = vf, problem.forever_obstacle
        self.kind, self.horizon, self.meta = vf.kind, vf.horizon, vf.meta

    def _lowered(self, states, values):
        return torch.where(self.obstacle.obstacle_function(states) >= 0, -torch.ones_like(values), values)

    def value(self, states, t):
        return self._lowered(states, self.vf.value(states, t))

    def gradients(self, states, t):
        return self.vf.gradients(states, t)

    def evaluate(self, states, t):
        values, grad, dvdt = self.vf.evaluate(states, t)
        return self._lowered(states, values), grad, dvdt


def tolerance(vf, states, t, cells=1.0, abs_tol=1e-6):
    grad, _ = vf.gradients(states, t)
    return cells * (grad.abs() * torch.tensor(vf.grid.spacings, dtype=grad.dtype)).sum(-1) + abs_tol


def test_identical_values_change_nothing(setup):
    problem, values, states, grid_run = setup
    out = certify(problem, values, values, states, settings=SETTINGS, certification=NEURAL_FINISH, grid_result=grid_run)
    report = out.report
    assert torch.equal(out.result.accepted, grid_run.accepted)
    assert torch.equal(out.neural_accepted, grid_run.accepted)
    assert torch.equal(out.result.reasons, grid_run.reasons)
    assert report.certified == report.neural_accepted == report.grid_only_accepted == int(grid_run.accepted.sum()) > 0
    assert report.grid_removed == 0 and report.iou == 1.0 and report.only_certified == report.only_grid == 0
    assert report.grid_im_level == pytest.approx(report.neural_im_level)
    data = report.to_json()
    assert set(data["grid_removed_reasons"]) == {r.name for r in GRID_REASONS}
    assert data["settings"] == NEURAL_FINISH.to_json()


def test_grid_finish_with_identical_values_accepts_the_same_states_no_later(setup):
    """The grid's I_M test with its tolerance holds wherever the run's own (V < l*) does, so with the
    grid values driving the run every grid-only state is accepted, at the same step or earlier."""
    problem, values, states, grid_run = setup
    out = certify(problem, values, values, states, settings=SETTINGS, grid_result=grid_run)
    assert bool((grid_run.accepted <= out.result.accepted).all()) and out.report.certified > 0
    both = grid_run.accepted
    assert bool((out.result.removal_times[both] <= grid_run.removal_times[both] + 1e-12).all())
    assert torch.equal(out.neural_accepted, grid_run.accepted)
    assert out.report.grid_removed == 0 and out.report.neural_im_level == pytest.approx(grid_run.im_level)
    assert out.result.im_level == pytest.approx(out.report.grid_im_level)


def test_reach_check_at_the_start_matches_an_independent_evaluation(setup):
    problem, values, states, _ = setup
    wrong = {**values, "reach_1": Shifted(values["reach_1"], -0.3)}
    raw = propagate(problem, wrong, states, settings=SETTINGS, checks=grid_checks(problem, values))
    at_start = (raw.reasons == int(Reason.GRID_REACH)) & (raw.removal_times == 0)
    vf = values["reach_1"]
    expected = ~(vf.value(states, -1.0) <= tolerance(vf, states, -1.0))
    assert torch.equal(at_start, expected)
    assert int(expected.sum()) > 0


@pytest.mark.parametrize("finish", ["grid", "neural"])
def test_biased_reach_network_loses_the_states_it_misleads(setup, finish):
    problem, values, states, grid_run = setup
    wrong = {**values, "reach_1": Shifted(values["reach_1"], -0.3)}
    out = certify(problem, wrong, values, states, settings=SETTINGS,
        certification=CertificationSettings(finish=finish), grid_result=grid_run)
    report = out.report
    assert report.grid_check_removals["GRID_REACH"] > 0
    # every certified state starts inside the grid's reach tube (the wrong net only adds optimism)
    reach = values["reach_1"]
    certified = out.result.accepted
    assert bool(certified.any())
    assert bool((reach.value(states[certified], -1.0) <= tolerance(reach, states[certified], -1.0)).all())
    assert report.neural_accepted - report.grid_removed - report.removed_otherwise + report.gained == report.certified
    assert report.gained == int((certified & ~out.neural_accepted).sum())
    if finish == "neural":
        assert bool((certified <= out.neural_accepted).all()) and report.gained == report.removed_otherwise == 0


def test_wrong_rclvf_is_caught_at_acceptance(setup):
    problem, values, states, grid_run = setup
    wrong = {**values, "rclvf": Squashed(values["rclvf"], 0.5)}
    out = certify(problem, wrong, values, states, settings=SETTINGS, certification=NEURAL_FINISH, grid_result=grid_run)
    report = out.report
    removed = out.result.reasons == int(Reason.GRID_STABILIZE)
    assert report.grid_removed == int(removed.sum()) == report.grid_removed_reasons["GRID_STABILIZE"] > 0
    assert bool(out.neural_accepted[removed].all()) and not bool(out.result.accepted[removed].any())
    assert report.neural_accepted == report.certified + report.grid_removed
    assert report.removed_otherwise == report.gained == 0
    assert report.certified == int(out.result.accepted.sum())
    overlap = set_overlap(out.result.accepted, grid_run.accepted)
    assert report.iou == pytest.approx(overlap["iou"]) and report.only_grid == overlap["only_b"]

    # per state, by hand: the removed ones end where the neural I_M holds them but the grid's does not
    grid_level = compute_im_level(problem, values["rclvf"], 2)
    neural_level = compute_im_level(problem, wrong["rclvf"], 2)
    rclvf = values["rclvf"]
    for row in removed.nonzero().flatten()[:3].tolist():
        tracked = propagate(problem, wrong, states[row : row + 1], settings=SETTINGS, track={"s": states[row]})
        end = tracked.trajectories["s"].states[-1:]
        assert tracked.trajectories["s"].reason == Reason.ACCEPTED
        assert float(wrong["rclvf"].value(end, 0.0)) < neural_level
        assert float(rclvf.value(end, 0.0)) >= grid_level + float(tolerance(rclvf, end, 0.0))

    # the certified ones: every point of the trajectory passes every grid check, the end lies in the grid I_M
    for row in out.result.accepted.nonzero().flatten()[:3].tolist():
        checked = propagate(problem, wrong, states[row : row + 1], settings=SETTINGS, track={"s": states[row]})
        assert_grid_confirms(problem, values, checked.trajectories["s"].states, grid_level)


def assert_grid_confirms(problem, values, path, grid_level, first_accept=False):
    """Every point of a certified trajectory ``path`` ``(K + 1, n)`` passes the grid's reach and avoid
    checks and its end lies in the grid's I_M; with ``first_accept`` no earlier stabilize point does."""
    delta = problem.frame_dt
    rclvf, avoid, reach = values["rclvf"], values["avoid_forever"], values["reach_1"]
    for k, x in enumerate(path):
        x = x.reshape(1, -1)
        if k * delta <= 1.0 + 1e-9:
            t = k * delta - 1.0
            assert float(reach.value(x, t)) <= float(tolerance(reach, x, t))
        assert float(avoid.value(x, 0.0)) <= float(tolerance(avoid, x, 0.0))
        if first_accept and k * delta >= 1.0 - 1e-9 and k < path.shape[0] - 1:
            assert float(rclvf.value(x, 0.0)) >= grid_level + float(tolerance(rclvf, x, 0.0))
    end = path[-1:]
    assert float(rclvf.value(end, 0.0)) < grid_level + float(tolerance(rclvf, end, 0.0))


@pytest.mark.parametrize("finish", ["grid", "neural"])
def test_given_neural_result_equals_the_rerun(setup, finish):
    problem, values, states, _ = setup
    wrong = {**values, "rclvf": Squashed(values["rclvf"], 0.5)}
    alone = propagate(problem, wrong, states, settings=SETTINGS)
    cert = CertificationSettings(finish=finish)
    a = certify(problem, wrong, values, states, settings=SETTINGS, certification=cert)
    b = certify(problem, wrong, values, states, settings=SETTINGS, certification=cert, neural_result=alone)
    assert torch.equal(a.neural_accepted, alone.accepted) and torch.equal(b.neural_accepted, alone.accepted)
    assert torch.equal(a.result.reasons, b.result.reasons)
    assert a.report.to_json() == b.report.to_json()
    with pytest.raises(ValueError, match="other candidate states"):
        certify(problem, wrong, values, states[:5], settings=SETTINGS, certification=cert, neural_result=alone)


def test_strict_tolerance_removes_at_least_as_much(setup):
    problem, values, states, grid_run = setup
    loose = certify(problem, values, values, states, settings=SETTINGS,
        certification=CertificationSettings(cells=2.0, finish="neural"))
    strict = certify(problem, values, values, states, settings=SETTINGS,
                     certification=CertificationSettings(cells=0.0, abs_tol=0.0, finish="neural"))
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
    [({"cells": -1.0}, "cells"), ({"abs_tol": math.nan}, "abs_tol"), ({"im_refine": 0}, "im_refine"),
     ({"finish": "network"}, "finish")],
)
def test_settings_validation(kwargs, match):
    with pytest.raises(ValueError, match=match):
        CertificationSettings(**kwargs)


def test_grid_checks_need_every_grid_value(setup):
    problem, values, _, _ = setup
    with pytest.raises(ValueError, match="missing"):
        grid_checks(problem, {k: v for k, v in values.items() if k != "rclvf"})
    with pytest.raises(ValueError, match="GridValueFunction"):
        grid_checks(problem, {**values, "reach_1": Shifted(values["reach_1"], 0.0)})


def test_explain_rejections_matches_the_run_and_names_the_biased_value(setup):
    problem, values, states, _ = setup
    shift = 0.05
    wrong = {**values, "reach_1": Shifted(values["reach_1"], shift)}
    run = propagate(problem, wrong, states, settings=SETTINGS)
    rejected = ~run.accepted
    table = explain_rejections(problem, wrong, values, states[rejected], settings=SETTINGS)
    # batched == per state: the explained trajectories end as in the full run
    assert torch.equal(table.reasons, run.reasons[rejected])
    assert torch.allclose(table.removal_times, run.removal_times[rejected].to(table.removal_times))
    empty = table.reasons == int(Reason.EMPTY_ACS)
    assert bool(empty.any())
    for row in range(table.reasons.numel()):
        assert (table.culprit[row] != "") == bool(empty[row]) and table.mode[row] != "not_reproduced"
        if table.mode[row] == "above_band":
            assert float(table.value[row]) > float(table.band_upper[row])
        elif table.mode[row] == "halfspace":
            assert float(table.slack[row]) < 0
    # the biased reach "network" is blamed where it empties the ACS, off the grid value by exactly the bias
    reach = [r for r in range(len(table.culprit)) if table.culprit[r] == "reach_1"]
    assert reach and any(table.mode[r] == "above_band" for r in reach)
    for r in reach:
        assert float(table.value[r] - table.reference_value[r]) == pytest.approx(shift, abs=1e-9)
        assert float(table.grad_error[r]) == pytest.approx(0.0, abs=1e-12)
    groups = table.summary()
    assert sum(g["count"] for g in groups) == table.reasons.numel()
    assert [g["count"] for g in groups] == sorted((g["count"] for g in groups), reverse=True)
    assert table.rows()[0]["reason"] == Reason(int(table.reasons[0])).name


def test_neural_error_ratio_closed_form(setup):
    problem, values, _, _ = setup
    delta = problem.frame_dt
    assert neural_error_ratio(problem, values, values, delta) == {"reach_1": 0.0, "avoid_forever": 0.0}
    shift = 0.01
    wrong = {**values, "reach_1": Shifted(values["reach_1"], shift)}
    ratio = neural_error_ratio(problem, wrong, values, delta, band=0.1, slices=3)
    nodes = problem.grid.states(torch.float64).reshape(-1, 2)
    speed = problem.dynamics.max_speed(nodes)
    smallest = math.inf
    for t in (-1.0, -0.5, 0.0):
        near = values["reach_1"].value(nodes, t).abs() < 0.1
        grad, dvdt = values["reach_1"].gradients(nodes[near], t)
        w = delta * ((grad.abs() * speed[near]).sum(-1) + dvdt.abs())
        smallest = min(smallest, float(w.min()))
    assert ratio["reach_1"] == pytest.approx(shift / smallest, rel=1e-9)
    assert ratio["avoid_forever"] == 0.0
    margin = neural_margin(problem, wrong, values, SETTINGS, factor=1.5)
    assert margin.margin == pytest.approx(1.5 * max(margin.error_ratio.values()))
    applied = margin.apply(SETTINGS)
    assert applied.acs.band_lower == pytest.approx(max(SETTINGS.acs.band_lower, margin.margin))
    assert applied.acs.sample_margin == pytest.approx(max(SETTINGS.acs.sample_margin, margin.margin))
    full = neural_error_ratio(problem, wrong, values, delta)  # 11 slices, a superset of the 3 above
    assert full["reach_1"] >= ratio["reach_1"] and margin.error_ratio == full
    wide = neural_margin(problem, wrong, values, SETTINGS, factor=100.0).apply(SETTINGS)
    assert wide.acs.band_lower == wide.acs.sample_margin == pytest.approx(100.0 * full["reach_1"])
    assert applied.sampling == SETTINGS.sampling and applied.acs.band_upper == SETTINGS.acs.band_upper
    with pytest.raises(ValueError, match="factor"):
        neural_margin(problem, wrong, values, SETTINGS, factor=-1.0)


def test_sampling_buffer_leaves_acs_membership_unchanged(setup):
    """Raising band_lower / sample_margin changes which control is drawn, never which states have an empty ACS."""
    problem, values, _, _ = setup
    states = Grid(problem.grid.lo, problem.grid.hi, (41, 41)).states().reshape(-1, 2)
    buffered = PropagationSettings(sampling="center", acs=ACSSettings(band_lower=20.0, sample_margin=20.0))
    plain = RASStepper(problem, values, SETTINGS)
    wide = RASStepper(problem, values, buffered, plain.im_level)
    for step in (0, 10, 19, 25):
        a = plain.admissible(plain.constraints(states, step)).empty
        b = wide.admissible(wide.constraints(states, step)).empty
        assert torch.equal(a, b)
        assert 0 < int(a.sum()) < a.numel()


def test_buffered_optimistic_network_is_still_certified_by_the_grid(setup):
    """A reach "network" too optimistic near its zero level set, run with the margin it earns: the grid
    check removes the states it misleads, and every certified state starts inside the grid's reach tube."""
    problem, values, states, grid_run = setup
    wrong = {**values, "reach_1": Shifted(values["reach_1"], -0.1)}
    margin = neural_margin(problem, wrong, values, SETTINGS)
    assert margin.margin > SETTINGS.acs.sample_margin
    out = certify(problem, wrong, values, states, settings=margin.apply(SETTINGS), certification=NEURAL_FINISH,
        grid_result=grid_run)
    assert out.report.grid_check_removals["GRID_REACH"] > 0
    certified = out.result.accepted
    assert bool(certified.any()) and bool((certified <= out.neural_accepted).all())
    reach = values["reach_1"]
    start = reach.value(states[certified], -1.0)
    assert bool((start <= tolerance(reach, states[certified], -1.0)).all())
    assert not bool((certified & ~grid_run.accepted).any())


def test_explain_rejections_of_a_certified_run_shows_the_grid_removals(setup):
    problem, values, states, _ = setup
    wrong = {**values, "rclvf": Squashed(values["rclvf"], 0.5)}
    out = certify(problem, wrong, values, states, settings=SETTINGS, certification=NEURAL_FINISH)
    removed = out.result.reasons == int(Reason.GRID_STABILIZE)
    table = explain_rejections(problem, wrong, values, states[removed], settings=SETTINGS,
                               checks=grid_checks(problem, values, NEURAL_FINISH))
    assert bool((table.reasons == int(Reason.GRID_STABILIZE)).all())
    assert set(table.mode) == {"grid_check"} and set(table.culprit) == {"rclvf"}
    neural_level = compute_im_level(problem, wrong["rclvf"], 2)
    grid_level = compute_im_level(problem, values["rclvf"], 2)
    assert bool((table.value < neural_level).all()) and bool((table.reference_value >= grid_level).all())


def test_grid_checks_pick_the_finish_rule(setup):
    problem, values, _, _ = setup
    assert isinstance(grid_checks(problem, values)[-1], GridFinishCheck)
    assert isinstance(grid_checks(problem, values, NEURAL_FINISH)[-1], GridStabilizeCheck)
    assert CertificationSettings().run_im_level == -math.inf and NEURAL_FINISH.run_im_level is None


@pytest.mark.parametrize("factor", [0.5, 0.2])
def test_grid_finish_never_accepts_outside_the_grid_im(setup, factor):
    """An R-CLVF "network" whose I_M claims states the grid denies (squashed): the grid's I_M test
    accepts each state at the first stabilize step the grid places it in its I_M and nowhere else,
    no GRID_STABILIZE removal, and it certifies every state the neural finish rule certifies (same
    trajectories up to that step) and more."""
    problem, values, states, grid_run = setup
    wrong = {**values, "rclvf": Squashed(values["rclvf"], factor)}
    out = certify(problem, wrong, values, states, settings=SETTINGS, grid_result=grid_run)
    old = certify(problem, wrong, values, states, settings=SETTINGS, certification=NEURAL_FINISH)
    assert out.report.grid_check_removals["GRID_STABILIZE"] == 0 and old.report.grid_removed > 0
    assert bool((old.result.accepted <= out.result.accepted).all())
    assert out.report.certified > old.report.certified
    grid_level = compute_im_level(problem, values["rclvf"], 2)
    assert out.report.grid_im_level == pytest.approx(grid_level)
    rows = out.result.accepted.nonzero().flatten()
    for row in rows[:: max(1, rows.numel() // 4)].tolist():
        tracked = propagate(problem, wrong, states[row : row + 1], settings=SETTINGS, track={"s": states[row]},
                            checks=grid_checks(problem, values), im_level=-math.inf)
        trajectory = tracked.trajectories["s"]
        assert trajectory.reason == Reason.ACCEPTED
        assert trajectory.end_time == pytest.approx(float(out.result.removal_times[row]))
        assert_grid_confirms(problem, values, trajectory.states, grid_level, first_accept=True)


def test_neural_stabilize_rate_changes_only_the_stabilize_halfspace(setup):
    problem, values, states, _ = setup
    slow = neural_problem(problem, 0.25)
    assert slow.hat_gamma == pytest.approx(0.25 * problem.hat_gamma) and slow.targets == problem.targets
    a, b = RASStepper(problem, values, SETTINGS), RASStepper(slow, values, SETTINGS, im_level=0.3)
    reach_a, reach_b = a.constraints(states, 0), b.constraints(states, 0)
    assert all(torch.equal(x.b, y.b) for x, y in zip(reach_a, reach_b))
    stab_a, stab_b = a.stabilize_constraint(states), b.stabilize_constraint(states)
    finite = torch.isfinite(stab_a.b)
    expected = stab_a.b + 0.75 * problem.hat_gamma * stab_a.values
    assert torch.allclose(stab_b.b[finite], expected[finite]) and torch.equal(stab_a.a, stab_b.a)
    for bad in (-0.1, math.inf):
        with pytest.raises(ValueError, match="stabilize rate"):
            neural_problem(problem, bad)


def test_slow_stabilize_rate_is_still_certified_by_the_grid(setup):
    """A squashed R-CLVF run at stabilize rate 0: the certified states' trajectories (under the neural
    problem) pass every grid check and end, at their first chance, in the grid's I_M."""
    problem, values, states, _ = setup
    wrong = {**values, "rclvf": Squashed(values["rclvf"], 0.5)}
    out = certified_run(problem, wrong, values, states, settings=SETTINGS, stabilize_rate=0.0)
    slow = neural_problem(problem, 0.0)
    assert out.grid_result is not None and out.report.certified > 0
    grid_level = compute_im_level(problem, values["rclvf"], 2)
    rows = out.result.accepted.nonzero().flatten()
    for row in rows[:: max(1, rows.numel() // 3)].tolist():
        tracked = propagate(slow, wrong, states[row : row + 1], settings=SETTINGS, track={"s": states[row]},
                            checks=grid_checks(slow, values), im_level=-math.inf)
        assert tracked.trajectories["s"].reason == Reason.ACCEPTED
        assert_grid_confirms(problem, values, tracked.trajectories["s"].states, grid_level, first_accept=True)


@pytest.mark.parametrize("finish", ["grid", "neural"])
def test_certified_robustness_reruns_the_certified_procedure(setup, finish):
    """Without a disturbance input every re-run repeats the certified run: its states all pass, the
    states it rejected all fail; Algorithm 1 alone at ``im_level = -inf`` accepts nothing."""
    problem, values, states, _ = setup
    wrong = {**values, "rclvf": Squashed(values["rclvf"], 0.5)}
    cert = CertificationSettings(finish=finish)
    out = certify(problem, wrong, values, states, settings=SETTINGS, certification=cert)
    accepted = out.result.accepted
    passed = certified_robustness_reruns(problem, wrong, values, states[accepted], settings=SETTINGS,
        certification=cert, seeds=[0, 1])
    assert passed.to_json()["failed_in_any_run"] == 0 and len(passed.runs) == 4
    rejected = certified_robustness_reruns(problem, wrong, values, states[~accepted][:20], settings=SETTINGS,
        certification=cert, seeds=[0],
                                    policies=["uniform"])
    assert bool(rejected.failed_any.all())
    empty = certified_robustness_reruns(problem, wrong, values, states[:0], settings=SETTINGS, certification=cert)
    assert empty.failed_any.numel() == 0 and not empty.runs


def test_grid_rclvf_is_solved_again_at_the_network_offset(setup):
    problem, values, _, _ = setup
    a = float(values["rclvf"].meta["a"])
    solver = SolverSettings(accuracy="medium")
    same = rclvf_at_network_offset(problem, values, {"rclvf": SimpleNamespace(spec=SimpleNamespace(offset=a))}, solver)
    assert same["rclvf"] is values["rclvf"]
    other = {"rclvf": SimpleNamespace(spec=SimpleNamespace(offset=a + 0.1))}
    out = rclvf_at_network_offset(problem, values, other, solver)
    assert out["reach_1"] is values["reach_1"] and out["avoid_forever"] is values["avoid_forever"]
    assert out["rclvf"].meta["a"] == pytest.approx(a + 0.1)
    direct = solve_value(dataclasses.replace(problem, rclvf_offset=a + 0.1), "rclvf", solver)
    assert torch.equal(out["rclvf"].values, direct.values)
    # a larger offset lowers h = ||x - p|| - a, so the R-CLVF is lower at every node (V(p) = -a there)
    assert bool((out["rclvf"].values <= values["rclvf"].values + 1e-12).all())
    assert float((values["rclvf"].values - out["rclvf"].values).max()) > 0.05


def test_network_without_im_is_still_certified_by_the_grid_finish(setup):
    """The grid's finish rule needs no I_M of the network's: a network R-CLVF that has none (its SRCIS
    reaches into the obstacle, where no trajectory goes) certifies what the grid values themselves do,
    and the report says the networks alone accept nothing; the neural finish rule cannot run."""
    problem, values, states, grid_run = setup
    wrong = {**values, "rclvf": LowInObstacle(values["rclvf"], problem)}
    with pytest.raises(EmptyIMError, match="I_M is empty"):
        compute_im_level(problem, wrong["rclvf"])
    same = certify(problem, values, values, states, settings=SETTINGS)
    out = certify(problem, wrong, values, states, settings=SETTINGS, grid_result=grid_run)
    assert torch.equal(out.result.accepted, same.result.accepted) and out.report.certified > 0
    assert bool((grid_run.accepted <= out.result.accepted).all())
    assert out.report.neural_accepted == 0 and out.report.neural_im_level is None
    assert out.report.gained == out.report.certified and out.report.grid_removed == 0
    with pytest.raises(EmptyIMError):
        certify(problem, wrong, values, states, settings=SETTINGS, certification=NEURAL_FINISH)
