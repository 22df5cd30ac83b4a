"""How a grid value keeps its frames in memory (:class:`ValueStorage`).

A value of ``F`` frames on a grid of ``N`` nodes and ``n`` dimensions holds ``F N`` node values; with every
frame's gradients stored beside them (``"stored"``) it holds ``F N (1 + n)`` numbers, ``1 + n`` times as many.
With ``"per_frame"`` gradients a frame's gradients are computed from its node values when a query first reads
the frame, by the same central differences, and kept for the ``frame_cache`` frames read last: the numbers a
query returns are the same either way (bit for bit), only the memory and the time differ. Algorithm 1 reads the
frames in time order, so a small cache packs each frame about once per run.

``float32`` stores the node values rounded to single precision (queries still interpolate in the compute
dtype). A stored value then differs from the solved one by at most ``max |V| * 2**-24`` at every node, and so
everywhere (interpolation is a convex combination of nodes): :attr:`GridValueFunction.storage_error
<neural_ras.grid.value_function.GridValueFunction.storage_error>`, which robust mode adds to the level margin of
the value's half-spaces and to the tests made with it, so that a state accepted on the stored values is
accepted on the solved ones.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import torch

from neural_ras.validation import check_number

STORAGE_DTYPES: dict[str, torch.dtype] = {"float64": torch.float64, "float32": torch.float32}
GRADIENT_STORAGE: tuple[str, ...] = ("per_frame", "stored")
FLOAT32_ROUNDING = 2.0**-24
"""Unit round-off of float32 (round to nearest): ``|fl(v) - v| <= |v| * 2**-24``."""


@dataclass(frozen=True)
class ValueStorage:
    """How a grid value keeps its frames (module docstring).

    Attributes:
        dtype: ``float64`` or ``float32``, the stored node values.
        gradients: ``per_frame`` (computed from the node values when a frame is read, the last ``frame_cache``
            kept) or ``stored`` (every frame's, computed once when the value is built or loaded).
        frame_cache: ``>= 1``, packed frames kept per value with ``per_frame`` gradients.
        max_error: ``> 0``, the largest storage error the margins are asked to absorb: a value whose rounding
            error ``max |V| * 2**-24`` exceeds it is refused with ``float32`` (its values are too large for the
            margins to stay small beside them).
        held_step_bytes: ``>= 0``, what robust mode keeps of its pooled held-step frames for the gate's re-runs
            (the first frames in time order; the others are made again, each in a fraction of a second).
    """

    dtype: str = "float64"
    gradients: str = "per_frame"
    frame_cache: int = 4
    max_error: float = 1e-4
    held_step_bytes: int = 1 << 28

    def __post_init__(self) -> None:
        if self.dtype not in STORAGE_DTYPES:
            raise ValueError(f"ValueStorage.dtype must be one of {list(STORAGE_DTYPES)}, got {self.dtype!r}")
        if self.gradients not in GRADIENT_STORAGE:
            raise ValueError(f"ValueStorage.gradients must be one of {list(GRADIENT_STORAGE)}, got {self.gradients!r}")
        check_number("ValueStorage.frame_cache", self.frame_cache, minimum=1, integer=True)
        check_number("ValueStorage.max_error", self.max_error, minimum=0, strict_minimum=True)
        check_number("ValueStorage.held_step_bytes", self.held_step_bytes, minimum=0, integer=True)

    @property
    def torch_dtype(self) -> torch.dtype:
        """The stored node values' torch dtype."""
        return STORAGE_DTYPES[self.dtype]

    def to_json(self) -> dict[str, Any]:
        """The settings as a JSON-ready dict."""
        return asdict(self)


DEFAULT_STORAGE = ValueStorage()
"""The storage of a value built or loaded without one."""
