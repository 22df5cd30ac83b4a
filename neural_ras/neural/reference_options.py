"""Where the grid reference of a network comes from and how the network is compared with it
(:class:`ReferenceSettings`), one set of settings for training's validation and ``neural-ras-verify``.

Training's ``validation`` section is :class:`ValidationSettings`: the reference settings *by inheritance*
plus the checkpoint monitor, so its keys stay flat (``validation.reference=file validation.path=<npz>``,
``validation.grid_shape=[101,101]``) and read the same as ``neural-ras-verify``'s top-level keys
(``reference=file path=<npz> grid_shape=[101,101]``): one name means one thing in both tools, and a
nested ``validation.reference.reference`` never appears. Each default is written once, here.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import ClassVar

from neural_ras.grid.settings import ACCURACY_PRESETS
from neural_ras.metrics import ERROR_BAND
from neural_ras.neural.options import check_choice
from neural_ras.validation import check_number, check_numbers

REFERENCE_SOURCES = ("none", "solve", "file")
MONITOR_MODES = ("min", "max")


@dataclass(frozen=True)
class ReferenceSettings:
    """A network's grid reference and its comparison (:func:`neural_ras.workflows.references.build_reference`).

    Attributes:
        reference: ``none`` (no comparison), ``solve`` (the grid value solved on ``grid_shape`` with the
            solver preset ``accuracy``) or ``file`` (read from ``path``).
        path: ``reference=file``: a ``neural-ras-grid`` npz, or a folder holding ``<value>.npz``.
        grid_shape: the grid of a solve (null: the problem's).
        accuracy: the solver preset of a solve (``low`` .. ``very_high``).
        slices: value-time slices ``-T .. 0`` of a finite-horizon value (a converged one has one).
        band: the max error is taken where ``|V_grid - level| < band``.
        level: ``auto`` (0; the grid's ``I_M`` level for the R-CLVF) or a number.
    """

    KEY: ClassVar[str] = "reference"
    """The config section the settings are read from (messages name ``<KEY>.<field>``; empty: top level)."""

    reference: str = "solve"
    path: str | None = None
    grid_shape: Sequence[int] | None = None
    accuracy: str = "medium"
    slices: int = 5
    band: float = ERROR_BAND
    level: float | str = "auto"

    def key(self, name: str) -> str:
        """The config key of field ``name`` (``validation.path``, or ``path`` at the top level)."""
        return f"{self.KEY}.{name}" if self.KEY else name

    def __post_init__(self) -> None:
        check_choice(self.key("reference"), self.reference, REFERENCE_SOURCES)
        if self.path is not None and not isinstance(self.path, str):
            raise ValueError(f"{self.key('path')} must be a file or folder name (a string) or null, got {self.path!r}")
        if self.reference == "file" and not self.path:
            raise ValueError(f"{self.key('reference')}=file needs {self.key('path')} (a GridValueFunction npz, or a "
                             "folder holding <value>.npz)")
        if self.reference != "file" and self.path:
            raise ValueError(f"{self.key('path')} is given but {self.key('reference')} is {self.reference}: set "
                             f"{self.key('reference')}=file to compare with it")
        if self.grid_shape is not None:
            check_numbers(self.key("grid_shape"), self.grid_shape, minimum=2, integer=True)
        check_choice(self.key("accuracy"), self.accuracy, list(ACCURACY_PRESETS))
        check_number(self.key("slices"), self.slices, minimum=1, integer=True)
        check_number(self.key("band"), self.band, minimum=0, strict_minimum=True)
        if self.level != "auto":
            check_number(f"{self.key('level')} ('auto' or a number)", self.level)

    @property
    def source(self) -> str:
        """Where the reference comes from, in words (for messages)."""
        if self.reference == "file":
            return f"file {self.path}"
        return f"solved at accuracy {self.accuracy}"


@dataclass(frozen=True)
class ValidationSettings(ReferenceSettings):
    """Training's ``validation`` section: the :class:`ReferenceSettings` of the run's value and the best
    checkpoint's ``monitor`` (a logged metric, ``val/iou`` by default; null or ``train/loss`` without a
    reference) and ``monitor_mode`` (``max`` or ``min``)."""

    KEY: ClassVar[str] = "validation"

    monitor: str | None = "val/iou"
    monitor_mode: str = "max"

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.monitor is not None and not isinstance(self.monitor, str):
            raise ValueError(f"validation.monitor must be a logged metric's name or null, got {self.monitor!r}")
        check_choice("validation.monitor_mode", self.monitor_mode, MONITOR_MODES)
