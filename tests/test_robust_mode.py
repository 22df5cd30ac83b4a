"""Robust mode on the disturbed 1D cart, where every set has a closed form.

``cart1d_disturbed``: ``x' = x + u + d``, ``|u| <= 1``, ``|d| <= 0.3``; target 1 ``|x - 0.3| <= 0.15``
by ``s = 0.5``, target 2 ``|x + 0.2| <= 0.15`` in ``[0.5, 1.5]``, then stabilize to 0. Against the worst
disturbance the cart moves towards a point ``y`` with ``x' >= x + c`` (``c = u_max - d_max``), so the
robust reach tube of ``[a, b]`` over ``tau`` seconds is
``[(a + c) e^{-tau} - c, (b - c) e^{-tau} + c]``. The chained values solve with ``u_max = 0.9`` (the
solver's control reserve of 0.1), ``c = 0.6``:

* ``chain_2``: target 2's tube over its one-second window (the finish set covers target 2);
* ``chain_1``: target 1 cut down to ``chain_2``'s set, over half a second. Its right end lies left of
  the paper's ``reach_1`` (``c = 0.7``, target 1 whole): from the right end of ``reach_1`` the worst
  disturbance lets the cart meet target 1 at a point from which target 2 is out of reach.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch
from closed_loop import rollout_fails
from hydra import compose, initialize_config_dir
from scipy import stats

from neural_ras.acs import HeldStepBound, HeldStepCache
from neural_ras.certification import GateSettings, clopper_pearson_upper, falsification_gate
from neural_ras.certification.gate import SCENARIO_OVERDRAW, _scenario_pairs
from neural_ras.configs import config_dir
from neural_ras.controller import ACSController
from neural_ras.grid.settings import SolverSettings
from neural_ras.grid.storage import ValueStorage
from neural_ras.grid.value_function import GridValueFunction
from neural_ras.ground_truth import compute_problem_values, solve_value
from neural_ras.problem import load_problem
from neural_ras.propagation import PropagationSettings, Reason, propagate
from neural_ras.propagation.modes import PaperMode, RobustMode, resolve_mode
from neural_ras.workflows.ras import run_ras

SHAPE = 101
H = 4.0 / (SHAPE - 1)
C_CHAINED = 0.9 - 0.3
C_PAPER = 1.0 - 0.3


def tube(a: float, b: float, tau: float, c: float) -> tuple[float, float]:
    """The closed-form robust reach tube of ``[a, b]`` over ``tau`` seconds."""
    return (a + c) * math.exp(-tau) - c, (b - c) * math.exp(-tau) + c


CHAIN_2 = tube(-0.35, -0.05, 1.0, C_CHAINED)
CHAIN_1 = tube(0.15, min(0.45, CHAIN_2[1]), 0.5, C_CHAINED)
REACH_1 = tube(0.15, 0.45, 0.5, C_PAPER)


@pytest.fixture(scope="module")
def cart():
    problem = load_problem("cart1d_disturbed", {"shape": [SHAPE]})
    settings = SolverSettings()
    values = {}
    with torch.inference_mode(False):
        for name in ("rclvf", "finish", "chain_2", "chain_1", "reach_1", "reach_2"):
            values[name] = solve_value(problem, name, settings, dependencies=values)
    states = torch.linspace(-1.0, 1.0, 101, dtype=torch.float64).unsqueeze(-1)
    return problem, values, states


def good_interval(value, horizon: float, problem) -> tuple[float, float]:
    x = problem.grid.states(torch.float64)
    inside = x[value.value(x, -horizon) <= 0, 0]
    assert inside.numel() > 0
    return float(inside.min()), float(inside.max())


@pytest.mark.parametrize(("name", "horizon", "closed"), [("chain_2", 1.0, CHAIN_2), ("chain_1", 0.5, CHAIN_1)])
def test_chained_values_are_the_closed_form_tubes_from_inside(cart, name, horizon, closed):
    problem, values, _ = cart
    lo, hi = good_interval(values[name], horizon, problem)
    assert closed[0] - 1e-9 <= lo <= closed[0] + 2 * H
    assert closed[1] - 2 * H <= hi <= closed[1] + 1e-9


def test_chain_1_cuts_the_hand_over_off_the_paper_reach_tube(cart):
    problem, values, _ = cart
    _, chained_hi = good_interval(values["chain_1"], 0.5, problem)
    _, paper_hi = good_interval(values["reach_1"], 0.5, problem)
    assert REACH_1[1] - 2 * H <= paper_hi <= REACH_1[1] + 1e-9
    assert paper_hi - chained_hi >= (REACH_1[1] - CHAIN_1[1]) - H


@pytest.mark.parametrize(("reserve", "c"), [(None, 1.0), (0.1, 0.9)])
def test_without_a_disturbance_the_chained_values_keep_the_whole_control_box(reserve, c):
    """On the undisturbed cart (``x' = x + u``, target ``|x| <= 0.5`` by 1 s) ``chain_1`` chained to a finish
    value good everywhere is target 1's deadline set, ``tube(-0.5, 0.5, 1, c)``: with the default reserve
    (None) the whole box, ``c = 1`` (no other signal can break the one simulated trajectory), and with an
    explicit 0.1, ``c = 0.9``."""
    problem = load_problem("cart1d", {"shape": [201]})
    h = 4.0 / 200
    good_everywhere = torch.full((2, 201), -10.0, dtype=torch.float64)
    finish = GridValueFunction(problem.grid, good_everywhere, torch.tensor([-5.0, 0.0]), "reach_avoid",
                               {"problem": problem.name, "name": "finish"})
    chain_1 = solve_value(problem, "chain_1", SolverSettings(control_reserve=reserve), dependencies={"finish": finish})
    assert chain_1.meta["control_reserve"] == pytest.approx(1.0 - c)
    lo, hi = good_interval(chain_1, 1.0, problem)
    closed = tube(-0.5, 0.5, 1.0, c)
    assert closed[0] - 1e-9 <= lo <= closed[0] + 2 * h
    assert closed[1] - 2 * h <= hi <= closed[1] + 1e-9


@pytest.fixture(scope="module")
def runs(cart):
    problem, values, states = cart
    gate = GateSettings(scenario_runs=300)
    out = {}
    for mode in ("paper", "robust"):
        result = propagate(problem, values, states, settings=PropagationSettings(mode=mode))
        out[mode] = (result, *falsification_gate(problem, values, result, gate=gate))
    return out


def test_paper_mode_accepts_states_that_another_disturbance_signal_fails(runs):
    result, gated, report = runs["paper"]
    assert int(result.accepted.sum()) > 0
    assert report.falsified_states > 0
    assert bool((gated.reasons[result.accepted & ~gated.accepted] == int(Reason.FALSIFIED)).all())


def test_robust_mode_accepts_a_set_no_adversary_falsifies(runs, cart):
    _, _, states = cart
    result, gated, report = runs["robust"]
    paper = runs["paper"][1]
    assert int(result.accepted.sum()) >= int(paper.accepted.sum())
    assert torch.equal(gated.accepted, result.accepted)
    assert report.falsified_states == 0
    assert report.scenario is not None and report.scenario.failures == 0
    accepted = states[result.accepted, 0]
    assert float(accepted.min()) >= CHAIN_1[0] - 1e-9
    assert float(accepted.max()) <= CHAIN_1[1] + 1e-9


def test_more_draws_keep_draw_zero_and_only_add_states(cart):
    problem, values, states = cart
    one = propagate(problem, values, states, settings=PropagationSettings(mode="paper"))
    three = propagate(problem, values, states, settings=PropagationSettings(mode="paper", draws=3))
    assert torch.equal(three.draw_accepted[:, 0], one.accepted)
    assert bool((three.accepted | ~one.accepted).all())
    assert torch.equal(three.accepted, three.draw_accepted.any(-1))


def test_one_batch_of_mixed_adversaries_runs_each_row_as_its_adversary_alone(runs, cart):
    """The gate's single batch (every adversary's rows together) against one run per adversary."""
    problem, values, states = cart
    result, _, report = runs["robust"]
    settings = dataclasses.replace(result.settings, sampling="uniform")
    suite = report.adversaries
    assert len(suite) >= 5
    count = states.shape[0]
    mixed = propagate(problem, values, states.repeat(len(suite), 1), settings=settings,
                      keys=result.draw_keys[:, 0].repeat(len(suite)),
                      disturbances=[policy for policy in suite for _ in range(count)], im_level=result.im_level)
    for i, policy in enumerate(suite):
        alone = propagate(problem, values, states, settings=dataclasses.replace(settings, disturbance=policy),
                          keys=result.draw_keys[:, 0], im_level=result.im_level)
        rows = slice(i * count, (i + 1) * count)
        assert torch.equal(mixed.reasons[rows], alone.reasons), policy
        assert torch.equal(mixed.removal_times[rows].isnan(), alone.removal_times.isnan()), policy
        assert torch.allclose(mixed.removal_times[rows].nan_to_num(), alone.removal_times.nan_to_num(), atol=0), policy


def test_a_held_step_cache_reuses_the_frames_and_changes_no_outcome(cart, monkeypatch):
    problem, values, states = cart
    computed = []
    frame = HeldStepBound._frame
    monkeypatch.setattr(HeldStepBound, "_frame", lambda self, k: computed.append(k) or frame(self, k))
    settings = PropagationSettings(mode="robust")
    alone = propagate(problem, values, states, settings=settings)
    first_run = len(computed)
    cache = HeldStepCache()
    runs_ = [propagate(problem, values, states, settings=settings, held_step_cache=cache) for _ in range(2)]
    assert first_run > 0 and len(computed) == 2 * first_run
    assert 0 < cache.used_bytes <= cache.budget_bytes
    for run in runs_:
        assert torch.equal(run.reasons, alone.reasons)
        assert torch.equal(run.removal_times.nan_to_num(-1.0), alone.removal_times.nan_to_num(-1.0))
    none_kept = HeldStepCache(budget_bytes=0)
    for _ in range(2):
        propagate(problem, values, states, settings=settings, held_step_cache=none_kept)
    assert len(computed) == 4 * first_run and none_kept.used_bytes == 0


def test_the_scenario_pairs_ride_the_gate_batch_and_count_only_on_surviving_states(runs, cart):
    """Paper mode's gate removes states: the bound keeps the first 300 pairs drawn on the survivors, and
    their failures are those of re-running exactly those pairs alone."""
    problem, values, _ = cart
    result, gated, report = runs["paper"]
    pick, signal = _scenario_pairs(result, GateSettings(), math.ceil(SCENARIO_OVERDRAW * 300))
    kept = gated.accepted[pick]
    assert int(kept.sum()) < pick.numel()
    kept &= kept.cumsum(0) <= 300
    assert report.scenario.runs == int(kept.sum()) == 300
    alone = propagate(problem, values, result.states[pick[kept]], im_level=result.im_level,
                      settings=dataclasses.replace(result.settings, disturbance="bang_bang_substep"),
                      keys=result.certified_keys()[pick[kept]], disturbance_keys=signal[kept])
    assert report.scenario.failures == int((~alone.accepted).sum())
    assert report.scenario.epsilon == clopper_pearson_upper(report.scenario.failures, report.scenario.runs, 1e-6)


def test_a_gate_that_removes_more_than_the_overdraw_tops_the_scenario_pairs_up(runs, cart, monkeypatch):
    """Without an overdraw, paper mode's removals leave fewer than 300 pairs on surviving states; the bound
    still rests on 300 runs: the batch's survivors and as many more pairs drawn on the gated set (an
    independent stream), whose failures are those of running them alone."""
    problem, values, _ = cart
    result, gated, _ = runs["paper"]
    gate = GateSettings(scenario_runs=300)
    monkeypatch.setattr("neural_ras.certification.gate.SCENARIO_OVERDRAW", 1.0)
    again, report = falsification_gate(problem, values, result, gate=gate)
    assert torch.equal(again.accepted, gated.accepted)
    pick, signal = _scenario_pairs(result, gate, 300)
    kept = gated.accepted[pick]
    assert 0 < int(kept.sum()) < 300
    assert report.scenario.runs == 300
    scenario = dataclasses.replace(result.settings, disturbance="bang_bang_substep")

    def failures(states_index, signals) -> int:
        alone = propagate(problem, values, result.states[states_index], im_level=result.im_level, settings=scenario,
                          keys=result.certified_keys()[states_index], disturbance_keys=signals)
        return int((~alone.accepted).sum())

    top_pick, top_signal = _scenario_pairs(gated, gate, 300 - int(kept.sum()), stream=1)
    assert not bool(torch.isin(top_signal, signal).any())
    assert report.scenario.failures == failures(pick[kept], signal[kept]) + failures(top_pick, top_signal)


def _sampling(settings: PropagationSettings, problem) -> str:
    """The run's sampling policy, as the stepper resolves it."""
    return settings.checked_sampling(resolve_mode(settings.mode, problem).sampling(settings.sampling))


def test_sampling_auto_is_value_optimal_in_robust_mode_and_refuses_repeated_draws(cart):
    problem, values, states = cart
    assert _sampling(PropagationSettings(mode="robust"), problem) == "value_optimal"
    assert _sampling(PropagationSettings(mode="paper"), problem) == "uniform"
    assert _sampling(PropagationSettings(mode="robust", sampling="uniform", draws=4), problem) == "uniform"
    with pytest.raises(ValueError, match="draws=4 with sampling 'value_optimal'"):
        _sampling(PropagationSettings(mode="robust", draws=4), problem)
    with pytest.raises(ValueError, match="draws=4 with sampling 'value_optimal'"):
        propagate(problem, values, states, settings=PropagationSettings(mode="robust", draws=4))
    with pytest.raises(ValueError, match="draws=2 with sampling 'center'"):
        PropagationSettings(sampling="center", draws=2)


@pytest.mark.parametrize(("name", "shape", "robust_delta"), [
    ("paper_dubins_pi", None, 0.05),  # the heading turns pi * 0.1 / (2 pi / 51) = 2.55 cells in a frame
    ("cart1d_disturbed", [101], 0.01),  # at most 3.3 * 0.01 / 0.04 = 0.8 cells
    ("cart1d_disturbed", [401], 0.005),  # 3.3 cells: two held steps a frame
])
def test_robust_mode_holds_a_control_for_at_most_two_cells_of_motion(name, shape, robust_delta):
    problem = load_problem(name, {"shape": shape} if shape else None)
    assert RobustMode(problem).delta(None) == pytest.approx(robust_delta)
    assert PaperMode(problem).delta(None) == problem.frame_dt
    assert RobustMode(problem).delta(0.02) == 0.02


def test_disturbances_must_name_one_policy_per_candidate(cart):
    problem, values, states = cart
    with pytest.raises(ValueError, match="one policy per candidate"):
        propagate(problem, values, states, settings=PropagationSettings(mode="paper"), disturbances=["zero"])
    with pytest.raises(ValueError, match="unknown disturbance 'gust'"):
        propagate(problem, values, states[:1], settings=PropagationSettings(mode="paper"), disturbances=["gust"])


@pytest.mark.parametrize(("failures", "runs_"), [(0, 500), (3, 500), (10, 14000)])
def test_clopper_pearson_bound_has_the_binomial_tail_beta(failures, runs_):
    beta = 1e-6
    upper = clopper_pearson_upper(failures, runs_, beta)
    assert stats.binom.cdf(failures, runs_, upper) == pytest.approx(beta, rel=1e-6)
    if failures == 0:
        assert upper == pytest.approx(1 - beta ** (1 / runs_), rel=1e-9)


def test_robust_obstacle_is_the_edge_strip_without_a_forever_obstacle(cart):
    problem, _, _ = cart
    x = torch.tensor([[-2.0], [-2.0 + 1.9 * H], [-2.0 + 2.1 * H], [0.0], [2.0 - 1.9 * H], [2.0]], dtype=torch.float64)
    inside = problem.robust_obstacle_function(x) >= 0
    assert inside.tolist() == [True, True, False, False, True, True]


def test_robust_ras_run_hands_out_a_controller_that_meets_every_deadline(tmp_path):
    """``neural-ras-ras`` on the disturbed cart: robust by default, the chained values solved and
    fingerprinted, the gate's certificate in the report, and the controller rebuilt from the run's
    folder meets both deadlines and enters I_M under a bang-bang signal the run never saw."""
    with initialize_config_dir(version_base="1.3", config_dir=str(config_dir())):
        cfg = compose(config_name="ras", overrides=[
            "problem=cart1d_disturbed", "grid.shape=[81]", "candidates.shape=[41]", "gate.scenario_runs=200",
            "plot=false", f"grid_dir={tmp_path}/grid", f"output_dir={tmp_path}/ras",
        ])
    report = run_ras(cfg)
    assert report["mode"] == "robust" and report["accepted"] > 0
    assert report["gate"]["falsified_states"] == 0 and report["gate"]["scenario"]["failures"] == 0
    assert any("adversaries" in line for line in report["certificate"]["passed"])
    for name in ("chain_1", "chain_2", "finish", "rclvf"):
        meta = GridValueFunction.load(tmp_path / "grid" / f"{name}.npz").meta
        assert meta["fingerprint"]["value"] == name
    chain_1 = GridValueFunction.load(tmp_path / "grid" / "chain_1.npz")
    assert chain_1.meta["fingerprint"]["chained_to"]["value"] == "chain_2"
    with np.load(tmp_path / "ras" / "ras.npz") as ras:
        states = torch.from_numpy(ras["states"][ras["accepted"]])
    controller = ACSController.from_ras_run(tmp_path / "ras")
    rollout = controller.rollout(states, 3.5, disturbance="bang_bang_substep", seed=7,
                                 keys=controller.keys_for(states))
    problem = controller.problem
    step = round(1 / controller.delta)
    assert bool((problem.targets[0].target_function(rollout.states[step // 2]) <= 0).all())
    assert bool((problem.targets[1].target_function(rollout.states[3 * step // 2]) <= 0).all())
    assert bool(rollout.in_im[-1].all())


def test_without_a_disturbance_the_gate_removes_nothing_and_auto_is_paper():
    problem = load_problem("cart1d", {"shape": [61]})
    values = compute_problem_values(problem, SolverSettings(accuracy="medium"))
    states = torch.linspace(-1.0, 1.0, 41, dtype=torch.float64).unsqueeze(-1)
    settings = PropagationSettings()
    assert resolve_mode(settings.mode, problem).name == "paper"
    result = propagate(problem, values, states, settings=settings)
    assert result.mode.name == "paper"
    gated, report = falsification_gate(problem, values, result)
    assert int(result.accepted.sum()) > 0
    assert report.adversaries == [] and report.scenario is None and report.falsified_states == 0
    assert torch.equal(gated.accepted, result.accepted) and torch.equal(gated.reasons, result.reasons)


def test_the_states_the_gate_falsifies_fail_in_the_controllers_own_closed_loop(runs, cart):
    """Replayed with the ACS controller (the closed loop a user runs, not the propagation loop), every
    paper-mode state the gate removed fails under one of the gate's adversaries."""
    problem, values, states = cart
    result, gated, report = runs["paper"]
    removed = (result.accepted & ~gated.accepted).nonzero().flatten()
    assert removed.numel() > 0
    controller = ACSController(problem, values, result.settings, im_level=result.im_level)
    keys = result.draw_keys[removed, 0]
    failed = torch.zeros(removed.numel(), dtype=torch.bool)
    for policy in report.adversaries:
        failed |= rollout_fails(controller, states[removed], keys, policy)
    assert bool(failed.all()), states[removed][~failed].tolist()


def test_robust_acceptances_succeed_in_the_controllers_own_closed_loop(runs, cart):
    """The same replay for robust mode's accepted states: no adversary of the gate breaks any of them."""
    problem, values, states = cart
    result, _, report = runs["robust"]
    accepted = result.accepted.nonzero().flatten()
    controller = ACSController(problem, values, result.settings, im_level=result.im_level)
    keys = result.draw_keys[accepted, 0]
    for policy in report.adversaries:
        failed = rollout_fails(controller, states[accepted], keys, policy)
        assert not bool(failed.any()), (policy, states[accepted][failed].tolist())


def test_float32_values_certify_no_state_the_float64_values_reject(runs, cart):
    """Values kept in float32 (their rounding folded into the level margins and I_M's level) accept a subset of
    what the float64 values accept, on twice as many candidates as the module's, and the gate falsifies none of
    them."""
    problem, values, _ = cart
    names = resolve_mode("robust", problem).value_names()
    lean = {name: GridValueFunction(values[name].grid, values[name].values, values[name].times, values[name].kind,
                                    values[name].meta, storage=ValueStorage(dtype="float32")) for name in names}
    assert all(lean[name].storage_error > 0 for name in names)
    states = torch.linspace(-1.0, 1.0, 201, dtype=torch.float64).unsqueeze(-1)
    settings = PropagationSettings(mode="robust")
    full = propagate(problem, values, states, settings=settings)
    rounded = propagate(problem, lean, states, settings=settings)
    assert rounded.im_level < full.im_level
    assert int(rounded.accepted.sum()) > 0
    assert not bool((rounded.accepted & ~full.accepted).any()), states[rounded.accepted & ~full.accepted].tolist()
    gated, report = falsification_gate(problem, lean, rounded, gate=GateSettings(scenario_runs=300))
    assert report.falsified_states == 0 and torch.equal(gated.accepted, rounded.accepted)


def test_a_batch_stepped_in_blocks_gives_every_row_the_same_run(runs, cart):
    """Blocks of rows (``batch_rows``) step on their own: the outcome of every row, and so the gate's, is the one
    of the whole batch at once."""
    problem, values, states = cart
    result, gated, report = runs["robust"]
    blocked = dataclasses.replace(result.settings, batch_rows=7)
    again = propagate(problem, values, states, settings=blocked)
    assert torch.equal(again.reasons, result.reasons) and torch.equal(again.accepted, result.accepted)
    assert torch.equal(again.removal_times.nan_to_num(-1.0), result.removal_times.nan_to_num(-1.0))
    assert again.iterations == result.iterations
    gated_blocks, report_blocks = falsification_gate(problem, values, again, gate=GateSettings(scenario_runs=300))
    assert torch.equal(gated_blocks.accepted, gated.accepted)
    assert report_blocks.falsified_pairs == report.falsified_pairs
    assert report_blocks.scenario.failures == report.scenario.failures
