"""Soundness of Algorithm 1 by an independent simulation: every tracked state's recorded controls and
realised disturbances are replayed with the exact flow of a held input (tests/replay.py, no code shared
with the propagation); the real targets are checked at their deadlines and the forever obstacle densely
between frames, every removal must be justified by the replay, and accepted states are driven on by the
ACS controller's stabilize-avoid block and must stay inside ``I_M`` and clear of the obstacle.

Settings are passed in full, so the runs keep their meaning if the defaults change."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from coarse_values import coarse_values
from replay import Spec, ball, box_obstacle, double_integrator_flow, dubins_flow, replay, step_at, violations

from neural_ras.controller import ACSController
from neural_ras.domain import Grid
from neural_ras.grid.settings import SolverSettings
from neural_ras.ground_truth import compute_problem_values
from neural_ras.problem import Problem
from neural_ras.propagation import PropagationSettings, RASResult, Reason, propagate
from neural_ras.propagation.disturbances import schedule_for

DI_OBSTACLE = ball([0.0, 1.0], 0.5)
DI_TARGETS = [ball([0.0, 0.0], 0.5), ball([-0.5, -1.0], 0.5)]
DI_SPECS = {
    "paper_di1": Spec(double_integrator_flow, DI_TARGETS[:1], [1.0], lambda x: -DI_OBSTACLE(x)),
    "paper_di2": Spec(double_integrator_flow, DI_TARGETS, [1.0, 2.0], lambda x: -DI_OBSTACLE(x)),
}
DI_SPECS["paper_di3"] = DI_SPECS["paper_di2"]


def settings_for(**changes) -> PropagationSettings:
    """Algorithm 1's settings in full (paper mode: the paper's uniform sampling, worst-case disturbance)."""
    base = {"mode": "paper", "delta": 0.01, "substeps": 2, "sampling": "uniform", "disturbance": "worst_case",
            "stabilize_budget": 5.0, "seed": 0}
    return PropagationSettings(**{**base, **changes})


def tracked_run(problem, values, states, settings) -> RASResult:
    """Algorithm 1 with every state of ``states`` ``(N, n)`` tracked (beside one candidate)."""
    track = {f"s{k}": states[k] for k in range(states.shape[0])}
    return propagate(problem, values, states[:1], settings=settings, track=track)


def check_replays(spec: Spec, result: RASResult, *, tolerance: float, periodic: tuple[int, ...] = ()) -> dict[str, int]:
    """Replay every tracked trajectory; assert that it agrees with the recorded states (to ``tolerance``,
    ``periodic`` dims modulo 2 pi) and that :func:`replay.violations` finds nothing. Returns the reasons' counts."""
    trajectories = list(result.trajectories.values())
    path = replay(spec, trajectories, delta=result.delta)
    counts: dict[str, int] = {}
    for row, tr in enumerate(trajectories):
        gap = path.starts[row, : tr.states.shape[0]] - tr.states.numpy()
        for d in periodic:
            gap[:, d] = np.angle(np.exp(1j * gap[:, d]))
        assert np.abs(gap).max() <= tolerance, f"{tr.states[0].tolist()}: the replay departs by {np.abs(gap).max()}"
        found = violations(spec, tr, path, row, delta=result.delta)
        assert not found, (tr.states[0].tolist(), tr.reason.name, tr.end_time, found)
        counts[tr.reason.name] = counts.get(tr.reason.name, 0) + 1
    return counts


def continue_accepted(spec: Spec, problem, values, result: RASResult, settings, *, seconds: float) -> None:
    """Drive the accepted tracked states on for ``seconds`` with the ACS controller in its stabilize-avoid
    block (its controls, the run's disturbance policy, motion from the exact flow); assert that every
    step start stays inside ``I_M`` and the dense path clear of the forever obstacle.

    On these coarse grids the R-CLVF's stabilize ACS is empty at some states inside ``I_M`` (where the
    grid's ``dV/dx2`` is nearly 0; measured 2-15 % of the (state, step) pairs), and the controller then
    takes the R-CLVF's optimal control; more than 30 % would mean the stabilize block does not work."""
    x = torch.stack([tr.states[-1] for tr in result.trajectories.values() if tr.reason == Reason.ACCEPTED])
    controller = ACSController(problem, values, settings)
    stepper = controller.stepper
    keys = torch.arange(x.shape[0])
    tau = np.linspace(0.0, stepper.delta, 33)
    first = step_at(max(tr.end_time for tr in result.trajectories.values()), stepper.delta)
    steps = range(first, first + step_at(seconds, stepper.delta))
    empty = 0
    for step in steps:
        level = values["rclvf"].value(x, 0.0)
        assert bool((level < result.im_level).all()), f"left I_M at step {step}: V = {float(level.max())}"
        decision = controller.control(x, step * stepper.delta, keys)
        empty += int(decision.empty.sum())
        schedule = schedule_for(stepper, settings.disturbance, stepper.constraints(x, step), keys, step, x)
        d = schedule(0, x)  # the run's worst-case policy holds one disturbance over the step
        dense = spec.flow(x.numpy(), decision.controls.numpy(), d.numpy(), tau)
        assert spec.forever_obstacle(dense).max() <= 0, f"entered the forever obstacle in step {step}"
        x = problem.grid.wrap(torch.from_numpy(np.ascontiguousarray(dense[:, -1])))
    assert empty <= 0.3 * x.shape[0] * len(steps), f"empty stabilize-avoid ACS in {empty} (state, step) pairs"


CASES = {
    # name: (the shipped problem's coarse values, reasons the run must show)
    "problem1": (lambda: coarse_values("paper_di1", (81, 81), "high", reach_avoid=True), {"ACCEPTED", "EMPTY_ACS"}),
    "problem2": (lambda: coarse_values("paper_di2", (61, 61), "medium", convergence_tol=1e-3),
                 {"ACCEPTED", "EMPTY_ACS", "BUDGET_EXHAUSTED"}),
    "problem1_disturbed": (
        lambda: coarse_values("paper_di1", (41, 41), "medium", rclvf_offset=0.3, disturbance_bound=0.1),
        {"ACCEPTED", "EMPTY_ACS"},
    ),
}


@pytest.mark.parametrize("case", list(CASES))
def test_double_integrator_runs_replay_soundly(case):
    """Problems 1 and 2 (two targets in series) and problem 1 under ``|d| <= 0.1``: 17^2 states tracked,
    replayed, and the accepted ones (at least 8) driven on for 2 s inside ``I_M``."""
    solve, reasons = CASES[case]
    problem, values = solve()
    settings = settings_for(stabilize_budget=3.0)
    states = Grid(problem.grid.lo, problem.grid.hi, (17, 17)).states().reshape(-1, 2)
    result = tracked_run(problem, values, states, settings)
    counts = check_replays(DI_SPECS[problem.name], result, tolerance=1e-9)
    assert reasons <= set(counts) and counts["ACCEPTED"] >= 8, counts
    continue_accepted(DI_SPECS[problem.name], problem, values, result, settings, seconds=2.0)


def test_disturbed_problem3_runs_replay_soundly():
    """Problem 3 (``|d| <= 0.2``, two targets): on a grid a test affords its stabilize block accepts
    nothing (BENCHMARKS.md: not below 201^2), so this checks the reach-avoid block under the realised
    worst-case disturbance: both deadlines of every state that reaches the stabilize block, the obstacle
    and every removal."""
    problem, values = coarse_values("paper_di3", (61, 61), "medium", rclvf_offset=0.3, convergence_tol=1e-3)
    settings = settings_for(stabilize_budget=1.0)
    states = Grid(problem.grid.lo, problem.grid.hi, (17, 17)).states().reshape(-1, 2)
    result = tracked_run(problem, values, states, settings)
    counts = check_replays(DI_SPECS["paper_di3"], result, tolerance=1e-9)
    assert counts.get("BUDGET_EXHAUSTED", 0) >= 5, counts
    disturbances = torch.cat([tr.disturbances for tr in result.trajectories.values()])
    assert bool((disturbances.abs() == 0.2).all()), "the worst case lies on the box corners"


class Blind:
    """A value function minus a constant: far below its band everywhere, so its ACS constrains nothing
    (an avoid "network" that sees no obstacle) and only the real checks of Algorithm 1 remain."""

    def __init__(self, vf, shift: float = 100.0):
        self.vf, self.shift = vf, shift
        self.kind, self.horizon, self.meta = vf.kind, vf.horizon, vf.meta

    def value(self, states, t):
        return self.vf.value(states, t) - self.shift

    def gradients(self, states, t):
        return self.vf.gradients(states, t)

    def evaluate(self, states, t):
        values, grad, dvdt = self.vf.evaluate(states, t)
        return values - self.shift, grad, dvdt


def test_blind_avoid_value_leaves_soundness_to_the_real_checks():
    """With problem 1's avoid value made blind, states fly through the obstacle and only the real
    checks keep the RAS set sound. A long step (0.2 s, 8 RK4 sub-steps) makes paths cut the obstacle's
    edge between step ends, which only the sub-step checks catch; the replay finds no entry the run
    missed, no hit that is not there, no missed deadline."""
    problem, values = coarse_values("paper_di1", (81, 81), "high", reach_avoid=True)
    values = {**values, "avoid_forever": Blind(values["avoid_forever"])}
    settings = settings_for(delta=0.2, substeps=8)
    states = Grid(problem.grid.lo, problem.grid.hi, (31, 31)).states().reshape(-1, 2)
    result = tracked_run(problem, values, states, settings)
    counts = check_replays(DI_SPECS["paper_di1"], result, tolerance=1e-9)
    assert counts["HIT_OBSTACLE"] >= 20 and counts["ACCEPTED"] >= 50, counts


SMALL_DUBINS = {
    "name": "small_dubins",
    "dynamics": {"system": "dubins3d", "params": {"speed": 1.0, "control_bound": math.pi, "disturbance_bound": 0.1}},
    "targets": [{"type": "cylinder", "center": [1.5, 1.0], "radius": 0.7, "dims": [0, 1]}],
    "reach_times": [0.0, 2.0],
    "forever_obstacle": {"type": "union", "sets": [
        {"type": "cylinder", "center": [-1.5, -2.4], "radius": 0.5, "dims": [0, 1]},
        {"type": "box", "lo": [1.2, -2.8], "hi": [2.8, -2.2], "dims": [0, 1]},
    ]},
    "poi": [0.0, 0.0, 0.0], "norm_dims": [0, 1], "gamma": 0.2, "hat_gamma": 0.1, "rclvf_offset": 1.5, "frame_dt": 0.1,
    "grid": {"lo": [-3.5, -3.5, -math.pi], "hi": [3.5, 3.5, math.pi], "shape": [29, 29, 16]},
}
DUBINS_DISC, DUBINS_BOX = ball([-1.5, -2.4], 0.5, dims=[0, 1]), box_obstacle([1.2, -2.8], [2.8, -2.2], dims=[0, 1])
DUBINS_SPEC = Spec(dubins_flow(1.0), [ball([1.5, 1.0], 0.7, dims=[0, 1])], [2.0],
                   lambda x: np.maximum(-DUBINS_DISC(x), DUBINS_BOX(x)))


def test_small_dubins_runs_replay_soundly():
    """A small Dubins car (``|u| <= pi``, ``|d_i| <= 0.1``, periodic heading, a disc and a box avoided
    forever) on 29 x 29 x 16 values solved over at most 5 s (unconverged values are fine: soundness
    must hold for any values). RK4 departs from the exact arcs by its truncation error, so the replay
    agrees to 1e-5 only (measured: 4e-7 over at most 26 steps); some headings wrap past pi."""
    problem = Problem.from_config(SMALL_DUBINS)
    values = compute_problem_values(problem, SolverSettings(accuracy="medium", max_horizon=5.0))
    settings = settings_for(delta=0.1, substeps=2)
    states = Grid((-3.0, -3.0, -math.pi), (3.0, 3.0, math.pi), (9, 9, 8), periodic_dims=(2,)).states().reshape(-1, 3)
    result = tracked_run(problem, values, states, settings)
    counts = check_replays(DUBINS_SPEC, result, tolerance=1e-5, periodic=(2,))
    assert counts["ACCEPTED"] >= 50, counts
    jumps = torch.cat([tr.states[1:, 2] - tr.states[:-1, 2] for tr in result.trajectories.values()])
    assert float(jumps.abs().max()) > math.pi, "some heading wraps past pi (the periodic dimension is used)"
    continue_accepted(DUBINS_SPEC, problem, values, result, settings, seconds=2.0)
