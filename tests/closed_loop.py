"""The disturbed cart's task checked on a user's closed loop (:meth:`ACSController.rollout`), for the
robust-mode tests of grid and neural controllers."""

from __future__ import annotations

import torch

from neural_ras.controller import ACSController


def rollout_fails(controller: ACSController, states, keys, policy: str) -> torch.Tensor:
    """``(N,)`` bool: on ``cart1d_disturbed`` (deadlines 0.5 s and 1.5 s), the controller's closed loop under
    ``policy`` misses a deadline, meets an empty ACS before entering I_M after the last deadline, or never
    enters it within 3 s after it."""
    problem = controller.problem
    rollout = controller.rollout(states, 4.5, disturbance=policy, keys=keys)
    step = round(1 / controller.delta)
    missed = (problem.targets[0].target_function(rollout.states[step // 2]) > 0)
    missed |= problem.targets[1].target_function(rollout.states[3 * step // 2]) > 0
    after = rollout.in_im[3 * step // 2:]
    entered = after.any(0)
    first = torch.where(entered, after.to(torch.int64).argmax(0), torch.full_like(missed, after.shape[0] - 1,
                                                                                 dtype=torch.int64))
    steps = torch.arange(rollout.empty_acs.shape[0]).unsqueeze(-1)
    empty_before = (rollout.empty_acs & (steps < 3 * step // 2 + first.unsqueeze(0))).any(0)
    return missed | empty_before | ~entered
