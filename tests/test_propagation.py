"""Algorithm 1: batched == a per-state reference loop, real constraints along accepted trajectories,
problem 1 against the classic reach-avoid set, the paper's named trajectories, bad inputs."""

import dataclasses
import json
import math

import pytest
import torch
from analytic_values import CartAvoid, CartRCLVF, CartReach
from coarse_values import coarse_values

from neural_ras.acs import ACSSettings, intersect, sample, stabilize_halfspace, tightened, value_halfspace
from neural_ras.domain import Grid
from neural_ras.dynamics import Cart1D
from neural_ras.grid.settings import SolverSettings
from neural_ras.grid.value_function import GridValueFunction
from neural_ras.ground_truth import compute_problem_values
from neural_ras.problem import Problem, load_problem
from neural_ras.propagation import (
    EmptyIMError,
    PropagationSettings,
    Reason,
    compute_im_level,
    hash_uniform,
    propagate,
    state_keys,
)
from neural_ras.sets import Ball, Complement

DT = torch.float64


def cart_problem() -> Problem:
    """Cart: reach |x| <= 0.5 in [0, 1], avoid |x| >= 1 on [0, 0.5] and forever, stabilize to 0."""
    outside = Complement(Ball([0.0], 1.0))
    return Problem(
        name="cart_test",
        dynamics=Cart1D(),
        targets=(Ball([0.0], 0.5),),
        reach_times=(0.0, 1.0),
        obstacles=(outside,),
        avoid_times=(0.0, 0.5),
        forever_obstacle=outside,
        poi=(0.0,),
        norm_dims=(0,),
        gamma=0.5,
        hat_gamma=0.3,
        grid=Grid((-2.0,), (2.0,), (401,)),
        frame_dt=0.01,
    )


def cart_values():
    return {
        "reach_1": CartReach(0.5, 1.0),
        "avoid_1": CartAvoid(0.5),
        "avoid_forever": CartAvoid(math.inf),
        "rclvf": CartRCLVF(0.5),
    }


def reference_one_state(problem, values, x0, settings, im_level):
    """Algorithm 1 for one state, written out step by step (no batching, no shared stepper)."""
    dyn, acs = problem.dynamics, settings.acs
    delta = problem.frame_dt if settings.delta is None else settings.delta
    lo, hi = dyn.box("control", x0)
    x = x0.reshape(1, -1).clone()
    idx = state_keys(x0.reshape(1, -1))
    t_r, t_a = problem.reach_times, problem.avoid_times
    step, path = 0, [x[0]]
    while True:
        s = step * delta
        stab = None
        if s >= t_r[-1] - 1e-9:
            stab = stabilize_halfspace("rclvf", dyn, values["rclvf"], x, hat_gamma=problem.hat_gamma, settings=acs)
            windows_over = s >= t_a[-1] - 1e-9
            if windows_over and float(stab.values[0]) < im_level:
                return Reason.ACCEPTED, s, torch.stack(path)
            if step - round(t_r[-1] / delta) >= math.ceil(settings.stabilize_budget / delta - 1e-9):
                return Reason.BUDGET_EXHAUSTED, s, torch.stack(path)
        hs = []
        i = next((i for i in range(1, len(t_r)) if s < t_r[i] - 1e-9), None)
        if i is not None:
            hs.append(value_halfspace("r", dyn, values[f"reach_{i}"], x, t=s - t_r[i], delta=delta, settings=acs))
        else:
            hs.append(stab)
        j = next((j for j in range(1, len(t_a)) if s < t_a[j] - 1e-9), None)
        if j is not None:
            hs.append(value_halfspace("a", dyn, values[f"avoid_{j}"], x, t=s - t_a[j], delta=delta, settings=acs))
        hs.append(value_halfspace("f", dyn, values["avoid_forever"], x, t=0.0, delta=delta, settings=acs))
        full = intersect(hs, lo, hi, acs)
        if bool(full.empty[0]):
            return Reason.EMPTY_ACS, s, torch.stack(path)
        tight = intersect(tightened(hs), lo, hi, acs)
        if bool(tight.empty[0]):
            u = sample(full, "value_optimal", torch.zeros(1, 2, dtype=DT), hs[0].a)
        else:
            uniforms = torch.stack([hash_uniform(settings.seed, idx, step, v, DT) for v in range(2)], -1)
            u = sample(tight, settings.sampling, uniforms, hs[0].a)
        h = delta / settings.substeps
        pts = [x]
        for _ in range(settings.substeps):
            k1 = dyn.dynamics(x, u)
            k2 = dyn.dynamics(x + 0.5 * h * k1, u)
            k3 = dyn.dynamics(x + 0.5 * h * k2, u)
            k4 = dyn.dynamics(x + h * k3, u)
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            pts.append(x)
        pts = torch.cat(pts)
        step += 1
        path.append(x[0])
        hit = bool((problem.forever_obstacle.obstacle_function(pts) > 0).any())
        if j is not None:
            hit |= bool((problem.obstacles[j - 1].obstacle_function(pts) > 0).any())
        if hit:
            return Reason.HIT_OBSTACLE, s, torch.stack(path)
        if not bool(problem.grid.contains(x)[0]):
            return Reason.LEFT_GRID, step * delta, torch.stack(path)
        for k in range(1, len(t_r)):
            if abs(step * delta - t_r[k]) < 1e-9 and float(problem.targets[k - 1].target_function(x)[0]) > 0:
                return Reason.MISSED_TARGET, step * delta, torch.stack(path)


@pytest.mark.parametrize("sampling", ["uniform", "center", "value_optimal"])
def test_batched_equals_per_state_reference(sampling):
    problem, values = cart_problem(), cart_values()
    settings = PropagationSettings(sampling=sampling, stabilize_budget=2.0)
    states = torch.tensor(
        [[-1.2], [-0.95], [-0.8], [-0.6], [-0.3], [0.0], [0.2], [0.45], [0.7], [0.81], [0.9]], dtype=DT
    )
    track = {f"s{k}": states[k] for k in range(states.shape[0])}
    result = propagate(problem, values, states, settings=settings, track=track)
    assert result.iterations >= 100
    reasons = set()
    for k in range(states.shape[0]):
        reason, when, path = reference_one_state(problem, values, states[k], settings, result.im_level)
        reasons.add(reason)
        assert Reason(int(result.reasons[k])) == reason, f"state {states[k].item()}"
        assert abs(float(result.removal_times[k]) - when) < 1e-9
        tracked = result.trajectories[f"s{k}"]
        assert tracked.reason == reason
        assert torch.allclose(tracked.states[:, 0], path[:, 0], atol=1e-12, rtol=0), "same trajectory"
    assert Reason.ACCEPTED in reasons and len(reasons) >= 2


def test_cart_accepts_reach_set_and_rejects_the_rest():
    problem = cart_problem()
    states = torch.linspace(-1.5, 1.5, 151, dtype=DT).unsqueeze(-1)
    result = propagate(problem, cart_values(), states, settings=PropagationSettings())
    z = states[:, 0].abs()
    reach_set = z <= 1 - 0.5 / math.e
    assert not bool((result.accepted & ~reach_set).any()), "accepted outside the 1 s reach set"
    assert float(result.accepted[reach_set].double().mean()) > 0.85
    assert result.reason_counts()["ACCEPTED"] == int(result.accepted.sum())
    again = propagate(problem, cart_values(), states, settings=PropagationSettings(), im_level=result.im_level)
    assert torch.equal(again.reasons, result.reasons) and torch.equal(again.removal_times, result.removal_times)
    lower = propagate(problem, cart_values(), states, settings=PropagationSettings(), im_level=0.5 * result.im_level)
    assert lower.im_level == 0.5 * result.im_level  # a given level is used, not recomputed


@pytest.fixture(scope="module")
def di1_values():
    return coarse_values("paper_di1", (81, 81), "high", reach_avoid=True)


def test_problem1_ras_inside_classic_reach_avoid_and_nearly_all_of_it(di1_values):
    problem, values = di1_values
    states = problem.candidate_grid().states().reshape(-1, 2)
    result = propagate(problem, values, states, settings=PropagationSettings())
    v_ra = values["reach_avoid"].value(states, -1.0)
    accepted = result.accepted
    cell = max(problem.grid.spacings)
    assert bool((v_ra[accepted] <= cell).all()), "RAS set must lie in the reach-avoid set (up to a cell)"
    ra = v_ra <= 0
    assert float(accepted[ra].double().mean()) > 0.9, "the RAS set is nearly the whole reach-avoid set"
    assert int(accepted.sum()) > 0.9 * int(ra.sum())


def test_accepted_trajectories_satisfy_the_real_constraints(di1_values):
    problem, values = di1_values
    states = problem.candidate_grid().states().reshape(-1, 2)
    first = propagate(problem, values, states, settings=PropagationSettings())
    chosen = states[first.accepted][::7]
    track = {f"s{k}": chosen[k] for k in range(chosen.shape[0])}
    again = propagate(problem, values, chosen, settings=PropagationSettings(), track=track)
    assert bool(again.accepted.all()), "propagation of a state does not depend on its batch"
    steps_to_deadline = round(problem.reach_times[1] / again.delta)
    for name, tr in again.trajectories.items():
        assert tr.reason == Reason.ACCEPTED, name
        assert float(problem.targets[0].target_function(tr.states[steps_to_deadline : steps_to_deadline + 1])) <= 0
        assert bool((problem.forever_obstacle.obstacle_function(tr.states) <= 0).all())
        assert float(values["rclvf"].value(tr.states[-1:], 0.0)) < again.im_level
        assert tr.controls.abs().max() <= 1.0


def test_problem1_named_trajectory(di1_values):
    problem, values = di1_values
    states = torch.tensor([[1.9, 1.9]], dtype=DT)
    result = propagate(problem, values, states, settings=PropagationSettings(), track={"paper": (-1.0, 1.0)})
    assert result.trajectories["paper"].reason == Reason.ACCEPTED
    assert Reason(int(result.reasons[0])) == Reason.EMPTY_ACS


def test_problem2_named_trajectory_reaches_both_targets_on_a_coarse_grid():
    """Problem 2's (-1, 1) succeeds as in the paper on 61^2 values with the value-optimal sampler: target
    1 by 1 s, target 2 by 2 s (both checked on the recorded states), then ``I_M``, where the state is
    accepted after about 11 s (so the budget is 20 s)."""
    problem, values = coarse_values("paper_di2", (61, 61), "medium", convergence_tol=1e-3)
    settings = PropagationSettings(delta=0.01, substeps=2, sampling="value_optimal", disturbance="worst_case",
                                   stabilize_budget=20.0, seed=0)
    track = {"paper": problem.named_states[0].state}
    result = propagate(problem, values, torch.zeros(1, 2, dtype=DT), settings=settings, track=track)
    tr = result.trajectories["paper"]
    assert problem.named_states[0].expected == "success" and tr.reason == Reason.ACCEPTED, tr.reason.name
    for target, deadline in zip(problem.targets, problem.reach_times[1:]):
        assert float(target.target_function(tr.states[round(deadline / result.delta)])) <= 0
    assert float(values["rclvf"].value(tr.states[-1:], 0.0)) < result.im_level and tr.end_time > 2.0


@pytest.mark.parametrize("sampling", ["uniform", "value_optimal"])
def test_problem3_named_failures_fail(sampling):
    """Problem 3's (-0.96, 0.86) and (-0.49, 0.78) fail as in the paper: the first has an empty ACS at
    once (it lies outside the reach set of target 1), the second is removed before acceptance."""
    problem, values = coarse_values("paper_di3", (61, 61), "medium", rclvf_offset=0.3, convergence_tol=1e-3)
    settings = PropagationSettings(mode="paper", delta=0.01, substeps=2, sampling=sampling, disturbance="worst_case",
                                   stabilize_budget=1.0, seed=0)
    named = {ns.name: ns for ns in problem.named_states}
    track = {name: named[name].state for name in ("paper_fail_a", "paper_fail_b")}
    result = propagate(problem, values, torch.zeros(1, 2, dtype=DT), settings=settings, track=track)
    for name, tr in result.trajectories.items():
        assert named[name].expected == "failure" and tr.reason != Reason.ACCEPTED, (name, tr.reason.name)
    fail_a = result.trajectories["paper_fail_a"]
    assert fail_a.reason == Reason.EMPTY_ACS and fail_a.end_time == 0.0
    assert result.trajectories["paper_fail_b"].end_time >= 1.0, "it passes target 1's deadline first"


@pytest.mark.slow
def test_problem2_named_trajectory_with_value_optimal_sampling():
    """Problem 2's (-1, 1) succeeds as in the paper with the deterministic value-optimal sampler; with
    the paper's uniform sampler the outcome depends on the seed on coarse grids (see the report)."""
    problem = load_problem("paper_di2", {"shape": [101, 101]})
    values = compute_problem_values(problem, SolverSettings(accuracy="high"))
    track = {ns.name: ns.state for ns in problem.named_states}
    settings = PropagationSettings(sampling="value_optimal")
    result = propagate(problem, values, torch.zeros(1, 2, dtype=DT), settings=settings, track=track)
    for ns in problem.named_states:
        outcome = "success" if result.trajectories[ns.name].reason == Reason.ACCEPTED else "failure"
        assert outcome == ns.expected, f"{ns.name}: {result.trajectories[ns.name].reason.name}"


def test_bad_inputs_raise_clear_errors():
    problem, values = cart_problem(), cart_values()
    with pytest.raises(ValueError, match="non-empty"):
        propagate(problem, values, torch.zeros(0, 1, dtype=DT))
    with pytest.raises(ValueError, match="outside the grid"):
        propagate(problem, values, torch.tensor([[2.5]], dtype=DT))
    with pytest.raises(ValueError, match="not a multiple"):
        propagate(problem, values, torch.zeros(1, 1, dtype=DT), settings=PropagationSettings(delta=0.03))
    with pytest.raises(ValueError, match="missing"):
        propagate(problem, {"reach_1": values["reach_1"]}, torch.zeros(1, 1, dtype=DT))
    with pytest.raises(ValueError, match="kind"):
        propagate(problem, {**values, "avoid_1": values["avoid_forever"]}, torch.zeros(1, 1, dtype=DT))
    with pytest.raises(ValueError, match="horizon"):
        propagate(problem, {**values, "reach_1": CartReach(0.5, 0.5)}, torch.zeros(1, 1, dtype=DT))
    with pytest.raises(ValueError, match="unknown sampling"):
        PropagationSettings(sampling="random")
    with pytest.raises(ValueError, match="substeps must be an integer >= 1"):
        PropagationSettings(substeps=2.5)
    with pytest.raises(ValueError, match="must start at 0"):
        Problem(**{**problem.__dict__, "reach_times": (0.5, 1.0)})
    with pytest.raises(ValueError, match="reach_times"):
        Problem(**{**problem.__dict__, "reach_times": (0.0,)})


def test_srcis_meeting_the_obstacle_leaves_no_im():
    """The POI inside the forever obstacle: the smallest R-CLVF value there is V(0) = 0, so no
    invariant sublevel set clears the obstacle and Algorithm 1 refuses before propagating."""
    problem = dataclasses.replace(cart_problem(), forever_obstacle=Ball([0.0], 0.05))
    with pytest.raises(ValueError, match="I_M is empty"):
        propagate(problem, cart_values(), torch.zeros(1, 1, dtype=DT))


def test_rclvf_at_its_cap_everywhere_has_no_im():
    """Every node at the divergence cap: ``D_gamma`` is empty on the grid, so there is no ``I_M`` (values
    interpolated between capped nodes round to just below the cap, and count as capped)."""
    problem = dataclasses.replace(load_problem("paper_di1", {"shape": [41, 41]}), rclvf_offset=0.3)
    capped = GridValueFunction(problem.grid, torch.full((1, 41, 41), 100.0, dtype=DT), torch.zeros(1), "rclvf",
                               {"divergence_cap": 100.0})
    with pytest.raises(EmptyIMError):
        compute_im_level(problem, capped)


def test_settings_round_trip():
    settings = PropagationSettings(sampling="center", seed=3, acs=ACSSettings(band_lower=2.0))
    data = json.loads(json.dumps(settings.to_json()))
    assert data["acs"]["band_lower"] == 2.0
    assert PropagationSettings(**{**data, "acs": ACSSettings(**data["acs"])}) == settings
