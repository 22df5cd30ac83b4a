"""Checks of the numbers, lists, names and devices settings and problems are made of, each failing with a
message that names the value and what was expected (before any long computation starts)."""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from typing import Any

FILE_NAME = re.compile(r"[A-Za-z0-9_.-]+")
"""A plain file name: letters, digits, ``_``, ``-`` and ``.`` (no separator; ``.`` and ``..`` are refused)."""


def is_number(value: Any) -> bool:
    """A real number (int or float, not bool)."""
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _expected(
    integer: bool, minimum: float | None, maximum: float | None, strict_minimum: bool, allow_none: bool
) -> str:
    """What :func:`check_number` accepts, in words (``"an integer >= 1"``, ``"a finite number > 0 or null"``)."""
    kind = "an integer" if integer else "a finite number"
    bounds = []
    if minimum is not None:
        bounds.append(f"{'>' if strict_minimum else '>='} {minimum:g}")
    if maximum is not None:
        bounds.append(f"<= {maximum:g}")
    return " ".join([kind, " and ".join(bounds)]).strip() + (" or null" if allow_none else "")


def _number_ok(value: Any, integer: bool, minimum: float | None, maximum: float | None, strict_minimum: bool) -> bool:
    ok = (isinstance(value, int) and not isinstance(value, bool)) if integer else is_number(value)
    ok = ok and math.isfinite(value)
    if ok and minimum is not None:
        ok = value > minimum if strict_minimum else value >= minimum
    if ok and maximum is not None:
        ok = value <= maximum
    return ok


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
    if not _number_ok(value, integer, minimum, maximum, strict_minimum):
        raise ValueError(
            f"{label} must be {_expected(integer, minimum, maximum, strict_minimum, allow_none)}, got {value!r}"
        )
    return value


def check_numbers(
    label: str,
    values: Any,
    *,
    length: int | None = None,
    minimum: float | None = None,
    strict_minimum: bool = False,
    integer: bool = False,
) -> tuple[Any, ...]:
    """``values`` as a tuple if it is a list (or tuple) of numbers that each pass :func:`check_number`
    (``length`` entries when given), else a ValueError such as
    ``"grid.shape must be a list of integers >= 2, got 41"``."""
    ok = isinstance(values, Sequence) and not isinstance(values, (str, bytes))
    ok = ok and (length is None or len(values) == length)
    ok = ok and all(_number_ok(v, integer, minimum, None, strict_minimum) for v in values)
    if not ok:
        each = _expected(integer, minimum, None, strict_minimum, False).split(" ", 1)[1]
        each = each.replace("integer", "integers", 1).replace("finite number", "finite numbers", 1)
        size = "" if length is None else f"{length} "
        raise ValueError(f"{label} must be a list of {size}{each}, got {values!r}")
    return tuple(values)


def check_finite_tree(label: str, tree: Any) -> None:
    """Every float in a nested config (mappings and lists) is finite; a ValueError names the first
    NaN or infinite entry by its dotted key (``problem.dynamics.params.control_bound``)."""
    if isinstance(tree, Mapping):
        for key, value in tree.items():
            check_finite_tree(f"{label}.{key}", value)
    elif isinstance(tree, Sequence) and not isinstance(tree, (str, bytes)):
        for index, value in enumerate(tree):
            check_finite_tree(f"{label}.{index}", value)
    elif isinstance(tree, float) and not math.isfinite(tree):
        raise ValueError(f"{label} must be a finite number, got {tree!r}")


def check_file_name(label: str, value: Any) -> str:
    """``value`` if it is a plain file name (:data:`FILE_NAME`): it becomes part of output paths, so a
    separator or ``..`` would write outside the output root."""
    if not isinstance(value, str) or not FILE_NAME.fullmatch(value) or value in (".", ".."):
        raise ValueError(
            f"{label} must be a plain file name (letters, digits, '_', '-', '.'; not '.' or '..'), got {value!r}"
        )
    return value


def check_device(label: str, device: Any) -> str:
    """``device`` as a string if torch can use it here (``cpu``, or ``cuda[:k]`` with that GPU present)."""
    import torch

    try:
        parsed = torch.device(str(device))
    except (RuntimeError, TypeError) as err:
        raise ValueError(f"{label} {device!r} is not a torch device: {err}") from err
    if parsed.type == "cuda":
        count = torch.cuda.device_count() if torch.cuda.is_available() else 0
        if (parsed.index or 0) >= count:
            raise ValueError(f"{label} {str(device)!r} is not available here (this machine has {count} CUDA devices)")
    elif parsed.type == "mps" and not torch.backends.mps.is_available():
        raise ValueError(f"{label} 'mps' is not available here")
    return str(device)
