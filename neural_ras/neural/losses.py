"""Penalties of the training loss: the residual's (optionally weighted toward its large entries) and the
one-sided hinge of supervision by upper bounds.

Shapes: residuals, values and bounds are ``(N,)``; every penalty is a scalar mean over the batch.
"""

from __future__ import annotations

import torch
from torch import Tensor

NORMS: tuple[str, ...] = ("l1", "l2")


def _norm(x: Tensor, norm: str) -> Tensor:
    return x.abs() if norm == "l1" else x.square()


def residual_penalty(residuals: Tensor, norm: str = "l2", power: float = 0.0) -> Tensor:
    """``mean(w |r|)`` (``l1``) or ``mean(w r^2)`` (``l2``) with weights ``w = (|r| / mean |r|)^power``,
    taken as constants (detached, mean about 1), so ``power > 0`` shifts the loss toward the largest
    residuals without changing its scale much; ``power = 0`` is the plain mean."""
    penalty = _norm(residuals, norm)
    if power == 0.0:
        return penalty.mean()
    size = residuals.detach().abs()
    weights = (size / size.mean().clamp_min(torch.finfo(size.dtype).tiny)).pow(power)
    return (weights * penalty).mean()


def upper_bound_hinge(values: Tensor, bounds: Tensor, norm: str = "l2") -> Tensor:
    """``mean(max(V - B, 0))`` (``l1``) or its square (``l2``): zero wherever the network is at or below
    its upper bound ``B``, a pull down wherever it is above."""
    return _norm(torch.relu(values - bounds), norm).mean()
