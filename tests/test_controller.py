"""The ACS controller (CSSP): controls lie in the ACS, rollouts reuse Algorithm 1's steps."""

import math

import pytest
import torch
from analytic_values import CartRCLVF, CartReach
from test_propagation import cart_problem, cart_values

from neural_ras.acs import contains
from neural_ras.controller import ACSController
from neural_ras.propagation import PropagationSettings, Reason, propagate

DT = torch.float64


def test_controls_are_admissible_and_empty_sets_fall_back():
    problem = cart_problem()
    ctrl = ACSController(problem, cart_values(), PropagationSettings())
    x = torch.linspace(-1.1, 1.1, 45, dtype=DT).unsqueeze(-1)
    for s in (0.0, 0.5, 1.0, 2.0):
        decision = ctrl.control(x, s)
        step = int(s / ctrl.delta + 1e-9)
        halfspaces = ctrl.stepper.constraints(x, step)
        lo, hi = problem.dynamics.box("control", x)
        ok = contains(halfspaces, decision.controls, lo, hi)
        assert bool(ok[~decision.empty].all()), f"s = {s}: a control outside the ACS"
        assert bool(decision.empty[x[:, 0].abs() > 1.0].all()), "beyond the obstacle the ACS is empty"
        assert bool(((decision.controls >= lo) & (decision.controls <= hi)).all())
    one = ctrl.control(torch.tensor([0.3], dtype=DT), 0.0)
    assert one.controls.shape == (1, 1)


def test_rollout_matches_propagation_for_accepted_states():
    problem, values = cart_problem(), cart_values()
    settings = PropagationSettings(stabilize_budget=2.0)
    starts = torch.tensor([[-0.7], [0.2], [0.75]], dtype=DT)
    result = propagate(problem, values, starts, settings=settings, track={f"s{k}": starts[k] for k in range(3)})
    assert bool(result.accepted.all())
    rollout = ACSController(problem, values, settings).rollout(starts, duration=1.5)
    assert rollout.states.shape == (151, 3, 1) and rollout.controls.shape == (150, 3, 1)
    for k in range(3):
        tr = result.trajectories[f"s{k}"]
        n = tr.states.shape[0]
        assert torch.allclose(rollout.states[:n, k], tr.states, atol=1e-12), "same steps as Algorithm 1"
        assert tr.reason == Reason.ACCEPTED
    assert not bool(rollout.empty_acs.any()) and not bool(rollout.obstacle_hit.any())
    assert bool(rollout.in_im[-1].all())


def test_rollout_converges_to_the_poi():
    problem = cart_problem()
    values = {**cart_values(), "rclvf": CartRCLVF(0.5)}
    rollout = ACSController(problem, values, PropagationSettings(sampling="center")).rollout(
        torch.tensor([[0.4], [-0.45]], dtype=DT), duration=12.0
    )
    final = rollout.states[-1, :, 0].abs()
    assert bool((final < 0.05).all()), f"stabilize ACS with hat_gamma = 0.3 drives the cart to 0, got {final}"
    v = rollout.rclvf[100:]
    far = v[:-1] > 0.05
    decays = v[1:] <= v[:-1] * (1 - 0.3 * 0.01) + 1e-9
    assert bool(decays[far].all()), "away from the POI the R-CLVF decays at least at rate hat_gamma"


def test_bad_inputs():
    problem = cart_problem()
    ctrl = ACSController(problem, cart_values())
    with pytest.raises(ValueError, match="forward time"):
        ctrl.control(torch.zeros(1, 1, dtype=DT), -1.0)
    with pytest.raises(ValueError, match="states must be"):
        ctrl.control(torch.zeros(2, 3, dtype=DT), 0.0)
    with pytest.raises(ValueError, match="duration"):
        ctrl.rollout(torch.zeros(1, 1, dtype=DT), 0.0)
    with pytest.raises(ValueError, match="horizon"):
        ACSController(problem, {**cart_values(), "reach_1": CartReach(0.5, 0.2)})
    assert math.isfinite(ctrl.stepper.im_level)
