"""One-sided (upwind) first-derivative approximations ``D^-`` and ``D^+`` along one axis.

Every scheme is a pure function ``scheme(values, dim, spacing, periodic) -> (left, right)``: ``values``
is any tensor of node values, ``dim`` the tensor dimension to differentiate along, ``spacing`` the node
spacing; ``left`` (``D^-``, biased to the lower side) and ``right`` (``D^+``) have ``values``' shape.
Ghost cells come from :func:`neural_ras.grid.boundary.pad` (wrap or extrapolation away from zero).

Formulas follow Osher & Fedkiw, *Level Set Methods* (2003), ch. 3, written with the divided
differences ``v_j = (phi_j - phi_{j-1}) / dx``:

* ``upwind1``: first order, ``D^- = v_i``, ``D^+ = v_{i+1}``;
* ``eno2``: second-order ENO (the smaller second difference picks the stencil, left on ties);
* ``weno3``: third-order WENO (two 2-point substencils, linear weights 1/3 and 2/3);
* ``weno5``: Jiang-Shu fifth-order WENO with smoothness indicators ``13/12 (.)^2 + 1/4 (.)^2`` and
  ``alpha_k = d_k / (S_k + eps)^2``, ``eps = 1e-6``, linear weights 0.1, 0.6, 0.3.

The WENO weights are evaluated without per-weight divisions: ``alpha_1 : alpha_2 : alpha_3`` equals
``d_1 q_2 q_3 : d_2 q_1 q_3 : d_3 q_1 q_2`` with ``q_k = (S_k + eps)^2``, so a side costs one division
(divisions dominate the cost of a vectorised WENO sweep). ``q_k >= eps^2`` keeps the products
far from underflow, and they stay finite for any smoothness indicator below ``1e50`` in float64.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from torch import Tensor

from neural_ras.grid.boundary import pad

WENO_EPS = 1e-6
"""Jiang-Shu's epsilon in the WENO weights (the same constant as hj_reachability's)."""

DerivativePair = tuple[Tensor, Tensor]
SchemeFunction = Callable[[Tensor, int, float, bool], DerivativePair]


def _divided_differences(values: Tensor, dim: int, spacing: float, periodic: bool, width: int) -> list[Tensor]:
    """Pad by ``width`` and return the ``2 width`` shifted divided-difference views along ``dim``.

    Entry ``s`` (``0 <= s < 2 width``) holds ``v_{i - width + 1 + s} = (phi_{i-width+1+s} - phi_{i-width+s}) / dx``
    at every node ``i``, so entry ``width - 1`` is the backward difference and entry ``width`` the forward one.
    """
    padded = pad(values, dim, width, periodic)
    size = values.shape[dim]
    inv = 1.0 / spacing
    diffs = (padded.narrow(dim, 1, size + 2 * width - 1) - padded.narrow(dim, 0, size + 2 * width - 1)) * inv
    return [diffs.narrow(dim, s, size) for s in range(2 * width)]


def upwind1(values: Tensor, dim: int, spacing: float, periodic: bool) -> DerivativePair:
    """First-order one-sided differences."""
    v = _divided_differences(values, dim, spacing, periodic, 1)
    return v[0], v[1]


def _eno2_side(v1: Tensor, v2: Tensor, v3: Tensor, sign: float) -> Tensor:
    """``v2 + sign/2 * (v2 - v1 if |v2 - v1| <= |v3 - v2| else v3 - v2)``."""
    a, b = v2 - v1, v3 - v2
    return v2 + sign * 0.5 * a.where(a.abs() <= b.abs(), b)


def eno2(values: Tensor, dim: int, spacing: float, periodic: bool) -> DerivativePair:
    """Second-order ENO."""
    v = _divided_differences(values, dim, spacing, periodic, 2)
    return _eno2_side(v[0], v[1], v[2], 1.0), _eno2_side(v[1], v[2], v[3], -1.0)


def _weno3_side(v1: Tensor, v2: Tensor, v3: Tensor) -> Tensor:
    """Third-order WENO for ``D^-`` given ``(v_{i-1}, v_i, v_{i+1})`` (mirror the order for ``D^+``)."""
    q1 = ((v2 - v1) ** 2 + WENO_EPS) ** 2
    q2 = ((v3 - v2) ** 2 + WENO_EPS) ** 2
    w1, w2 = (1.0 / 3.0) * q2, (2.0 / 3.0) * q1
    return (w1 * (1.5 * v2 - 0.5 * v1) + w2 * (0.5 * (v2 + v3))) / (w1 + w2)


def weno3(values: Tensor, dim: int, spacing: float, periodic: bool) -> DerivativePair:
    """Third-order WENO."""
    v = _divided_differences(values, dim, spacing, periodic, 2)
    return _weno3_side(v[0], v[1], v[2]), _weno3_side(v[3], v[2], v[1])


def _weno5_combine(s1: Tensor, s2: Tensor, s3: Tensor, phi1: Tensor, phi2: Tensor, phi3: Tensor) -> Tensor:
    """Jiang-Shu weights ``d_k / (S_k + eps)^2`` (``d = 0.1, 0.6, 0.3``) applied to the substencil values."""
    q1 = (s1 + WENO_EPS) ** 2
    q2 = (s2 + WENO_EPS) ** 2
    q3 = (s3 + WENO_EPS) ** 2
    a1, a2, a3 = 0.1 * (q2 * q3), 0.6 * (q1 * q3), 0.3 * (q1 * q2)
    return (a1 * phi1 + a2 * phi2 + a3 * phi3) / (a1 + a2 + a3)


def weno5(values: Tensor, dim: int, spacing: float, periodic: bool) -> DerivativePair:
    """Fifth-order WENO (Jiang & Shu 1996; Osher & Fedkiw eqs. 3.28-3.39).

    With ``v0..v5 = v_{i-2}..v_{i+3}``, ``D^-`` uses ``(v0..v4)`` and ``D^+`` the mirrored ``(v5..v1)``;
    both sides share the four second differences ``v_k - 2 v_{k+1} + v_{k+2}``. Constant factors are
    multiplications (a division by a constant is not folded into one and costs a vector division).
    """
    v0, v1, v2, v3, v4, v5 = _divided_differences(values, dim, spacing, periodic, 3)
    c = [
        (13.0 / 12.0) * d * d for d in (v0 - 2.0 * v1 + v2, v1 - 2.0 * v2 + v3, v2 - 2.0 * v3 + v4, v3 - 2.0 * v4 + v5)
    ]
    sixth, third, five_sixths, seven_sixths, eleven_sixths = 1.0 / 6.0, 1.0 / 3.0, 5.0 / 6.0, 7.0 / 6.0, 11.0 / 6.0
    third2, third3 = third * v2, third * v3
    left = _weno5_combine(
        c[0] + 0.25 * (v0 - 4.0 * v1 + 3.0 * v2) ** 2,
        c[1] + 0.25 * (v1 - v3) ** 2,
        c[2] + 0.25 * (3.0 * v2 - 4.0 * v3 + v4) ** 2,
        third * v0 - seven_sixths * v1 + eleven_sixths * v2,
        five_sixths * v2 - sixth * v1 + third3,
        third2 + five_sixths * v3 - sixth * v4,
    )
    right = _weno5_combine(
        c[3] + 0.25 * (v5 - 4.0 * v4 + 3.0 * v3) ** 2,
        c[2] + 0.25 * (v4 - v2) ** 2,
        c[1] + 0.25 * (3.0 * v3 - 4.0 * v2 + v1) ** 2,
        third * v5 - seven_sixths * v4 + eleven_sixths * v3,
        five_sixths * v3 - sixth * v4 + third2,
        third3 + five_sixths * v2 - sixth * v1,
    )
    return left, right


@dataclass(frozen=True)
class Scheme:
    """A registered scheme: its function, ghost-cell width and formal order of accuracy."""

    name: str
    function: SchemeFunction
    width: int
    order: int


SCHEMES: dict[str, Scheme] = {
    s.name: s
    for s in (
        Scheme("upwind1", upwind1, 1, 1),
        Scheme("eno2", eno2, 2, 2),
        Scheme("weno3", weno3, 2, 3),
        Scheme("weno5", weno5, 3, 5),
    )
}


def get_scheme(name: str) -> Scheme:
    """Look a scheme up by name; unknown names raise a ValueError listing the known ones."""
    if name not in SCHEMES:
        raise ValueError(f"unknown spatial scheme {name!r}; expected one of {sorted(SCHEMES)}")
    return SCHEMES[name]
