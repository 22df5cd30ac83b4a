"""Implicit sets: ``phi(x) <= 0`` exactly on the set.

``phi`` is a signed distance where one is cheap (balls, cylinders, boxes) and a min/max
combination for unions and intersections. A target's function is ``r = phi`` (``<= 0`` inside, the
paper's sign) and an obstacle's is ``c = -phi`` (``>= 0`` inside).

All functions take states ``(..., n)`` and return ``(...)``.
"""

from __future__ import annotations

import abc
from collections.abc import Mapping, Sequence
from typing import Any

import torch
from torch import Tensor

from neural_ras.validation import check_number, check_numbers


class ImplicitSet(abc.ABC):
    """A set given by the sublevel ``{x : phi(x) <= 0}`` of a Lipschitz function."""

    @abc.abstractmethod
    def signed_distance(self, states: Tensor) -> Tensor:
        """``phi(x)``: ``(..., n)`` -> ``(...)``, ``<= 0`` inside."""

    @abc.abstractmethod
    def dims(self) -> tuple[int, ...]:
        """State dimensions the set constrains."""

    def target_function(self, states: Tensor) -> Tensor:
        """``r(x) = phi(x)``: ``<= 0`` inside (the set as a target)."""
        return self.signed_distance(states)

    def obstacle_function(self, states: Tensor) -> Tensor:
        """``c(x) = -phi(x)``: ``>= 0`` inside (the set as an obstacle)."""
        return -self.signed_distance(states)

    def contains(self, states: Tensor) -> Tensor:
        """Boolean mask ``phi(x) <= 0``: ``(...)``."""
        return self.signed_distance(states) <= 0

    def __or__(self, other: ImplicitSet) -> Union:
        return Union([self, other])

    def __and__(self, other: ImplicitSet) -> Intersection:
        return Intersection([self, other])

    def __invert__(self) -> Complement:
        return Complement(self)


def _vector(values: Sequence[float], name: str) -> tuple[float, ...]:
    out = tuple(float(v) for v in check_numbers(name, values))
    if not out:
        raise ValueError(f"{name} must have at least one entry, got {list(values)}")
    return out


def _select_dims(states: Tensor, dims: tuple[int, ...]) -> Tensor:
    """``states[..., dims]``: a view when ``dims`` is ``0 .. len - 1`` (the common case, and several times
    cheaper than the copying advanced index that any other subset needs)."""
    if dims == tuple(range(len(dims))):
        return states[..., : len(dims)]
    return states[..., list(dims)]


class Ball(ImplicitSet):
    """``||x[dims] - center||_2 <= radius``; over a subset of dims it is a cylinder.

    Args:
        center: one entry per constrained dim.
        radius: ``> 0``.
        dims: constrained state dims; default ``0 .. len(center) - 1``.
    """

    def __init__(self, center: Sequence[float], radius: float, dims: Sequence[int] | None = None) -> None:
        self.center = _vector(center, "center")
        self._dims = tuple(range(len(self.center))) if dims is None else tuple(int(d) for d in dims)
        if len(self._dims) != len(self.center):
            raise ValueError(f"ball dims {list(self._dims)} do not match center {list(self.center)}")
        self.radius = float(check_number("ball radius", radius, minimum=0, strict_minimum=True))

    def dims(self) -> tuple[int, ...]:
        return self._dims

    def signed_distance(self, states: Tensor) -> Tensor:
        center = torch.tensor(self.center, dtype=states.dtype, device=states.device)
        return torch.linalg.vector_norm(_select_dims(states, self._dims) - center, dim=-1) - self.radius

    def __repr__(self) -> str:
        return f"Ball(center={list(self.center)}, radius={self.radius}, dims={list(self._dims)})"


class Box(ImplicitSet):
    """Axis-aligned box ``lo <= x[dims] <= hi`` with its exact signed distance."""

    def __init__(self, lo: Sequence[float], hi: Sequence[float], dims: Sequence[int] | None = None) -> None:
        self.lo = _vector(lo, "lo")
        self.hi = _vector(hi, "hi")
        if len(self.lo) != len(self.hi) or any(a >= b for a, b in zip(self.lo, self.hi)):
            raise ValueError(f"box needs lo < hi entrywise, got lo {list(self.lo)} hi {list(self.hi)}")
        self._dims = tuple(range(len(self.lo))) if dims is None else tuple(int(d) for d in dims)
        if len(self._dims) != len(self.lo):
            raise ValueError(f"box dims {list(self._dims)} do not match lo {list(self.lo)}")

    def dims(self) -> tuple[int, ...]:
        return self._dims

    def signed_distance(self, states: Tensor) -> Tensor:
        lo = torch.tensor(self.lo, dtype=states.dtype, device=states.device)
        hi = torch.tensor(self.hi, dtype=states.dtype, device=states.device)
        q = (_select_dims(states, self._dims) - 0.5 * (lo + hi)).abs() - 0.5 * (hi - lo)
        outside = torch.linalg.vector_norm(q.clamp(min=0), dim=-1)
        inside = q.max(dim=-1).values.clamp(max=0)
        return outside + inside

    def __repr__(self) -> str:
        return f"Box(lo={list(self.lo)}, hi={list(self.hi)}, dims={list(self._dims)})"


class _Combination(ImplicitSet):
    def __init__(self, sets: Sequence[ImplicitSet]) -> None:
        if len(sets) < 1:
            raise ValueError(f"{type(self).__name__} needs at least one set")
        self.sets = tuple(sets)

    def dims(self) -> tuple[int, ...]:
        return tuple(sorted({d for s in self.sets for d in s.dims()}))

    def __repr__(self) -> str:
        return f"{type(self).__name__}({list(self.sets)})"


class Union(_Combination):
    """Union: ``phi = min_i phi_i``."""

    def signed_distance(self, states: Tensor) -> Tensor:
        return torch.stack([s.signed_distance(states) for s in self.sets], dim=0).min(dim=0).values


class Intersection(_Combination):
    """Intersection: ``phi = max_i phi_i``."""

    def signed_distance(self, states: Tensor) -> Tensor:
        return torch.stack([s.signed_distance(states) for s in self.sets], dim=0).max(dim=0).values


class Complement(ImplicitSet):
    """Complement: ``phi = -phi_inner`` (its boundary belongs to both sets)."""

    def __init__(self, inner: ImplicitSet) -> None:
        self.inner = inner

    def dims(self) -> tuple[int, ...]:
        return self.inner.dims()

    def signed_distance(self, states: Tensor) -> Tensor:
        return -self.inner.signed_distance(states)

    def __repr__(self) -> str:
        return f"Complement({self.inner!r})"


def make_set(spec: Mapping[str, Any]) -> ImplicitSet:
    """Build a set from a config mapping.

    Forms: ``{type: ball, center: [...], radius: r, dims: [...]}`` (``cylinder`` is an alias),
    ``{type: box, lo: [...], hi: [...], dims: [...]}``, ``{type: union|intersection, sets: [...]}``,
    ``{type: complement, set: {...}}``.
    """
    if not isinstance(spec, Mapping) or "type" not in spec:
        raise ValueError(f"a set spec must be a mapping with a 'type', got {spec!r}")
    kind = spec["type"]
    params = {k: v for k, v in spec.items() if k != "type"}
    try:
        if kind in ("ball", "cylinder"):
            return Ball(**params)
        if kind == "box":
            return Box(**params)
        if kind in ("union", "intersection"):
            parts = [make_set(s) for s in params.pop("sets")]
            if params:
                raise TypeError(f"unexpected keys {sorted(params)}")
            return (Union if kind == "union" else Intersection)(parts)
        if kind == "complement":
            return Complement(make_set(params["set"]))
    except (TypeError, KeyError) as err:
        raise ValueError(f"bad parameters for a {kind!r} set {dict(params)}: {err}") from err
    raise ValueError(f"unknown set type {kind!r}; expected ball, cylinder, box, union, intersection or complement")
