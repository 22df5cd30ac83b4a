"""Checks of the numbers settings and problems are made of, each failing with a message that names
the value and what was expected (before any long computation starts)."""

from __future__ import annotations

import math
from typing import Any


def is_number(value: Any) -> bool:
    """A real number (int or float, not bool)."""
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def check_number(
    label: str,
    value: Any,
    *,
    minimum: float | None = None,
    maximum: float | None = None,
    strict_minimum: bool = False,
    integer: bool = False,
    allow_none: bool = False,
) -> Any:
    """``value`` if it is a finite number within the bounds (an integer when ``integer``), else a
    ValueError such as ``"delta must be a finite number > 0, got nan"``.

    Args:
        label: how the message names the value (e.g. ``"PropagationSettings.delta"``).
        minimum: lower bound, inclusive unless ``strict_minimum``.
        maximum: inclusive upper bound.
        integer: require an ``int`` (a float with an integral value such as ``2.0`` is refused too:
            it is usually a typo or a unit mistake).
        allow_none: accept None (returned as is).
    """
    if value is None and allow_none:
        return None
    kind = "an integer" if integer else "a finite number"
    bounds = []
    if minimum is not None:
        bounds.append(f"{'>' if strict_minimum else '>='} {minimum:g}")
    if maximum is not None:
        bounds.append(f"<= {maximum:g}")
    expected = " ".join([kind, " and ".join(bounds)]).strip() + (" or null" if allow_none else "")
    ok = (isinstance(value, int) and not isinstance(value, bool)) if integer else is_number(value)
    ok = ok and math.isfinite(value)
    if ok and minimum is not None:
        ok = value > minimum if strict_minimum else value >= minimum
    if ok and maximum is not None:
        ok = value <= maximum
    if not ok:
        raise ValueError(f"{label} must be {expected}, got {value!r}")
    return value
