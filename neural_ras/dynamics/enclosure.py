"""Rigorous interval enclosures of control-affine dynamics over boxes of states, for proofs.

An enclosure of ``x' = f(x) + G_u(x) u + G_d(x) d`` over the states ``x in [lo, hi]`` (a box, ``(..., n)``
each), one held control ``u`` and every disturbance ``d`` in the box: ``(vlo, vhi)`` ``(..., n)`` with
``vlo <= x' <= vhi`` for every such ``x`` and ``d``. A system provides :meth:`drift_enclosure`
(:class:`~neural_ras.dynamics.base.ControlAffineDynamics`) and input matrices that do not depend on the
state (``constant_input_matrices``); a system without them cannot be proven (:func:`velocity_enclosure` says
so). Bounds are widened outwards by :data:`OUTWARD` (relative, plus the same absolute), which dominates the
few float64 roundings of each bound.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

OUTWARD = 1e-12
"""The outward widening of every enclosure bound (relative and absolute): float64 rounds each of the few
operations of a bound by at most ``2**-53`` relative."""
TWO_PI = 2 * math.pi


def widen(lo: Tensor, hi: Tensor) -> tuple[Tensor, Tensor]:
    """``[lo, hi]`` widened outwards by :data:`OUTWARD`."""
    return lo - OUTWARD * (1 + lo.abs()), hi + OUTWARD * (1 + hi.abs())


def _holds_point(lo: Tensor, hi: Tensor, point: float) -> Tensor:
    """Whether ``[lo, hi]`` holds ``point + 2 pi k`` for some integer ``k``."""
    return torch.ceil((lo - point) / TWO_PI) <= torch.floor((hi - point) / TWO_PI)


def interval_cos(lo: Tensor, hi: Tensor) -> tuple[Tensor, Tensor]:
    """``cos`` over ``[lo, hi]`` (elementwise, any width): the endpoints' range, widened to 1 where the
    interval holds a multiple of ``2 pi`` and to -1 where it holds an odd multiple of ``pi``."""
    a, b = torch.cos(lo), torch.cos(hi)
    out_lo = torch.where(_holds_point(lo, hi, math.pi), torch.full_like(a, -1.0), torch.minimum(a, b))
    out_hi = torch.where(_holds_point(lo, hi, 0.0), torch.ones_like(a), torch.maximum(a, b))
    return widen(out_lo, out_hi)


def interval_sin(lo: Tensor, hi: Tensor) -> tuple[Tensor, Tensor]:
    """``sin`` over ``[lo, hi]``: ``cos`` over ``[lo - pi/2, hi - pi/2]``."""
    return interval_cos(lo - 0.5 * math.pi, hi - 0.5 * math.pi)


def interval_product(alo: Tensor, ahi: Tensor, blo: Tensor, bhi: Tensor) -> tuple[Tensor, Tensor]:
    """``[a] * [b]``: the least and greatest of the four corner products."""
    corners = torch.stack([alo * blo, alo * bhi, ahi * blo, ahi * bhi])
    return corners.min(0).values, corners.max(0).values


def velocity_enclosure(dynamics, lo: Tensor, hi: Tensor, controls: Tensor) -> tuple[Tensor, Tensor]:
    """``(vlo, vhi)`` ``(..., n)``: every ``x'`` over the box ``[lo, hi]`` ``(..., n)`` under the held
    ``controls`` (``(..., m)`` or ``(m,)``) and every disturbance in the box (module docstring)."""
    if not dynamics.constant_input_matrices:
        raise ValueError(f"{type(dynamics).__name__} has state-dependent input matrices, which a proof cannot "
                         "enclose yet (expected constant_input_matrices = True)")
    flo, fhi = dynamics.drift_enclosure(lo, hi)
    point = lo.reshape(-1, lo.shape[-1])[:1]
    gu = dynamics.control_matrix(point)[0]
    control = (gu * controls.unsqueeze(-2)).sum(-1)
    vlo, vhi = flo + control, fhi + control
    if dynamics.disturbance_dim > 0:
        gd = dynamics.disturbance_matrix(point)[0]
        dlo, dhi = dynamics.box("disturbance", lo)
        low = torch.minimum(gd * dlo, gd * dhi).sum(-1)
        high = torch.maximum(gd * dlo, gd * dhi).sum(-1)
        vlo, vhi = vlo + low, vhi + high
    return widen(vlo, vhi)
