"""A warm start from a coarse grid value: the first training steps regress the network onto it.

Where a coarse grid solve is affordable (``init=coarse_grid``), the network first fits that grid value
for ``init.steps`` steps, then trains on its residual as usual. The regression batch of a step is the
sampler's uniform states spread over ``levels`` time levels: level ``j`` at time-to-go
``tau_j = (j + u) T / levels`` (``u`` uniform per step, from the step's own stream, so the batch is a
function of the step key alone), the target ``V_grid(x, -tau_j)``. A converged value (avoid forever,
R-CLVF) has one grid frame, the converged one: every level then sits at ``tau = T``, where the network
is read. Targets are capped at the R-CLVF's divergence cap; states off the coarse grid are dropped.

Shapes: states ``(N, n)``, tau and targets ``(N,)``.
"""

from __future__ import annotations

import torch
from torch import Tensor

from neural_ras.neural.collocation import CollocationSampler
from neural_ras.neural.residuals import ValueSpec
from neural_ras.value import ValueFunction


def warm_start_batch(
    sampler: CollocationSampler, spec: ValueSpec, reference: ValueFunction, step: int, levels: int, rank: int = 0
) -> tuple[Tensor, Tensor, Tensor]:
    """``(states, tau, targets)`` of warm-start step ``step``, in float64 on the CPU (see the module docstring)."""
    states, _ = sampler.sample(step, rank, dtype=torch.float64, tau_max=spec.horizon)
    shift = float(torch.rand(1, generator=sampler.generator(step, rank, stream=4), dtype=torch.float64))
    chunks = torch.tensor_split(states, levels)
    taus, targets = [], []
    for j, chunk in enumerate(chunks):
        tau = spec.horizon if spec.stationary else (j + shift) * spec.horizon / levels
        taus.append(torch.full((chunk.shape[0],), tau, dtype=torch.float64))
        targets.append(torch.as_tensor(reference.value(chunk, -tau), dtype=torch.float64))
    tau, target = torch.cat(taus), torch.cat(targets)
    if spec.cap is not None:
        target = target.clamp(max=spec.cap)
    keep = torch.isfinite(target)
    return states[keep], tau[keep], target[keep]

