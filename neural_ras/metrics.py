"""Metrics of a value function against a grid reference, on the grid nodes.

For every compared value time ``t`` (one slice per time for time-dependent values, one slice for
converged ones) the metrics over the nodes are:

* ``mse`` and ``max_abs_error`` of ``V - V_grid`` (over nodes where both are finite and inside
  the optional mask);
* ``max_error_band``: the largest ``|V - V_grid|`` where ``|V_grid - level| < band`` (the values that
  decide the level set);
* ``sign_agreement``: share of nodes where ``V <= level`` and ``V_grid <= level`` agree;
* ``iou``: intersection over union of ``{V <= level}`` and ``{V_grid <= level}``;
* ``false_safe``: share of *all* nodes where ``V <= level`` but ``V_grid > level`` (the network
  claims reachable / avoidable / inside, the grid says no); ``false_unsafe`` the converse.

An R-CLVF with a forever obstacle may also be compared at its *own* ``I_M`` level (:class:`OwnIM`): the
network's set ``{V <= own level}`` against the grid's ``{V_grid <= level}``, so the network's set is the one
it would hand to Algorithm 1 on its own, without the grid's level.

Signs: ``V <= level`` is the good set for every kind (``level = 0`` for reach and avoid sets; the
I_M level for R-CLVF sublevel sets). Non-finite grid values (outside ``D_gamma``) count as above
every level. Nodes are uniform, so node shares are volume shares of the domain.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import torch
from torch import Tensor

from neural_ras.domain import Grid
from neural_ras.io import json_ready
from neural_ras.value import ValueFunction

ERROR_BAND = 0.1
"""The half-width of the band ``|V_grid - level| < band`` where a value's max error is taken (the verification
and validation of networks, the neural runs' sampling buffer)."""


@dataclass(frozen=True)
class SliceMetrics:
    """Metrics at one value time ``t`` (see the module docstring)."""

    t: float
    mse: float
    max_abs_error: float
    max_error_band: float
    sign_agreement: float
    iou: float
    false_safe: float
    false_unsafe: float


@dataclass(frozen=True)
class OwnIM:
    """An R-CLVF's own ``I_M``: its level from the value function itself and the set metrics there.

    Attributes:
        level: the value function's own ``I_M`` level (None: it has no ``I_M``).
        metrics: ``{V <= level}`` against the reference's ``{V_grid <= reference level}`` (None without a level).
        reason: why there is no ``I_M`` (None when there is one).
    """

    level: float | None
    metrics: SliceMetrics | None = None
    reason: str | None = None

    def to_json(self) -> dict[str, Any]:
        return json_ready({"level": self.level, "reason": self.reason,
                           **({} if self.metrics is None else asdict(self.metrics))})


@dataclass(frozen=True)
class VerificationReport:
    """Per-slice metrics of one value function, with the level and band used (and an R-CLVF's own ``I_M``)."""

    name: str
    level: float
    band: float
    slices: list[SliceMetrics] = field(default_factory=list)
    own_im: OwnIM | None = None

    def summary(self) -> dict[str, float]:
        """Worst case over slices: mean ``mse``, max of the errors and false shares, min of ``iou`` and
        ``sign_agreement``."""
        if not self.slices:
            raise ValueError(f"report {self.name!r} has no slices")
        def col(key: str) -> list[float]:
            return [getattr(s, key) for s in self.slices]

        return {
            "mse": sum(col("mse")) / len(self.slices),
            "max_abs_error": max(col("max_abs_error")),
            "max_error_band": max(col("max_error_band")),
            "sign_agreement": min(col("sign_agreement")),
            "iou": min(col("iou")),
            "false_safe": max(col("false_safe")),
            "false_unsafe": max(col("false_unsafe")),
        }

    def to_json(self) -> dict[str, Any]:
        """The report as a JSON-ready dict (non-finite metrics as None)."""
        own = {} if self.own_im is None else {"own_im": self.own_im.to_json()}
        return json_ready({"name": self.name, "level": self.level, "band": self.band, "summary": self.summary(),
                           "slices": [asdict(s) for s in self.slices], **own})


def compare_values(
    values: Tensor,
    reference: Tensor,
    t: float = 0.0,
    level: float = 0.0,
    band: float = ERROR_BAND,
    mask: Tensor | None = None,
    value_level: float | None = None,
) -> SliceMetrics:
    """Metrics of ``values`` against ``reference`` at the same nodes (any equal shapes).

    ``mask`` (same shape, bool) restricts the error metrics; the set metrics use every node. The sets are
    ``{values <= value_level}`` (default ``level``) and ``{reference <= level}``.
    """
    if values.shape != reference.shape:
        raise ValueError(f"values {tuple(values.shape)} and reference {tuple(reference.shape)} differ in shape")
    v = values.detach().to(torch.float64).flatten()
    r = reference.detach().to(torch.float64).flatten()
    valid = torch.isfinite(v) & torch.isfinite(r)
    if mask is not None:
        valid &= mask.flatten().to(valid.device)
    err = (v - r).abs()[valid]
    near = valid & ((r - level).abs() < band)
    inside_v = torch.nan_to_num(v, nan=math.inf) <= (level if value_level is None else value_level)
    inside_r = torch.nan_to_num(r, nan=math.inf) <= level
    union = int((inside_v | inside_r).sum())
    total = v.numel()
    return SliceMetrics(
        t=float(t),
        mse=float(err.square().mean()) if err.numel() else math.nan,
        max_abs_error=float(err.max()) if err.numel() else math.nan,
        max_error_band=float((v - r).abs()[near].max()) if bool(near.any()) else 0.0,
        sign_agreement=float((inside_v == inside_r).double().mean()),
        iou=float((inside_v & inside_r).sum()) / union if union else 1.0,
        false_safe=float((inside_v & ~inside_r).double().sum()) / total,
        false_unsafe=float((~inside_v & inside_r).double().sum()) / total,
    )


@dataclass(frozen=True)
class GridReference:
    """Reference values on grid nodes at given value times.

    Attributes:
        name: the value's name.
        grid: the nodes.
        times: value times ``(S,)`` (``t <= 0``; one entry, any value, for converged values).
        values: ``(S, *grid.shape)`` reference values (NaN/inf outside ``D_gamma``).
        level: level of the compared sublevel sets.
        band: half-width of the band ``|V_grid - level| < band`` for ``max_error_band``.
        mask: optional ``grid.shape`` bool mask for the error metrics.
    """

    name: str
    grid: Grid
    times: Sequence[float]
    values: Tensor
    level: float = 0.0
    band: float = ERROR_BAND
    mask: Tensor | None = None

    def __post_init__(self) -> None:
        if tuple(self.values.shape) != (len(self.times), *self.grid.shape):
            raise ValueError(
                f"reference values {tuple(self.values.shape)} must be "
                f"(len(times)={len(self.times)}, *{self.grid.shape})"
            )


def reference_from_value_function(
    value_function: ValueFunction,
    grid: Grid,
    times: Sequence[float],
    level: float = 0.0,
    band: float = ERROR_BAND,
    mask: Tensor | None = None,
    name: str | None = None,
) -> GridReference:
    """Sample any :class:`neural_ras.value.ValueFunction` at ``grid``'s nodes and ``times``."""
    states = grid.states(torch.float64).reshape(-1, grid.ndim)
    values = torch.stack(
        [torch.as_tensor(value_function.value(states, float(t))).to(torch.float64).reshape(grid.shape) for t in times]
    )
    label = name or str(getattr(value_function, "meta", {}).get("name", getattr(value_function, "kind", "value")))
    return GridReference(label, grid, tuple(float(t) for t in times), values, level, band, mask)


def compare_on_reference(value_function: ValueFunction, reference: GridReference) -> VerificationReport:
    """Evaluate ``value_function`` on the reference's nodes and times and compare slice by slice."""
    grid = reference.grid
    states = grid.states(torch.float64).reshape(-1, grid.ndim)
    slices = []
    for k, t in enumerate(reference.times):
        values = torch.as_tensor(value_function.value(states, float(t))).reshape(grid.shape)
        slices.append(compare_values(values, reference.values[k], t, reference.level, reference.band, reference.mask))
    return VerificationReport(reference.name, reference.level, reference.band, slices)


def slice_times(horizon: float, count: int) -> list[float]:
    """``count`` value times evenly spread over ``[-horizon, 0]`` (``[0.0]`` for converged values)."""
    if count < 1:
        raise ValueError(f"count must be >= 1, got {count}")
    if not math.isfinite(horizon):
        return [0.0]
    if count == 1:
        return [-float(horizon)]
    return [-horizon + k * horizon / (count - 1) for k in range(count)]
