"""What ``ras.mode=sound``'s proof is run with (:class:`ProofSettings`)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

from neural_ras.validation import check_number

CERTIFICATES = ("held", "grid")
"""What :attr:`ProofSettings.certificate` may name."""


@dataclass(frozen=True)
class ProofSettings:
    """The proof's settings.

    Attributes:
        control_levels: evenly spaced values per control dimension the held control is chosen from (the box
            ends included; ``control_levels ** m`` candidates, at most 255).
        float_margin: every bound is compared with ``float_margin * (1 + max |V|)`` to spare, which dominates
            the float64 rounding of the bounds' arithmetic (a few dozen operations of relative error
            ``2**-53`` each).
        refine: the proof's cells split each grid cell into ``refine`` along every dim (the values' interpolant
            is the same function on them); the bounds' looseness shrinks with the cell, the work grows as
            ``refine ** n``.
        held_cells: the most grid cells a held step moves a state along any dim (the held step, with the
            dynamics' speed bound over the grid and a span every window is a multiple of,
            :func:`~neural_ras.certification.proof.sweep.step_base`); the work grows as its inverse, and each
            step's bounds give a little away, so fewer, longer steps prove more.
        im_refine: the same as ``refine`` for ``I_M``'s proof (one step, stationary; the same held step).
        im_rounds: the most rounds of ``I_M``'s fixed point (:mod:`~neural_ras.certification.proof.invariance`;
            each one held step's bound on the cells near ``I_M``): one that has not settled by then proves
            nothing.
        split: each proof cell's states are bounded in ``split`` slices along every dim the drift depends on
            (:func:`~neural_ras.certification.proof.bounds.cell_parts`), each with its own displacement box and
            multiplier, one control for the cell; the work of a step grows as ``split ** k`` (``k`` such dims),
            the memory of the bounds a little.
        enclosure_steps: the sub-steps each held step's displacement and sweep are enclosed over
            (:func:`~neural_ras.certification.proof.bounds.held_move`): the boxes follow the motion's change over
            the step the more closely the more there are; the work of building the bounds grows with them.
        multipliers: how many multipliers ``lambda``, evenly spaced in ``[0, 1]`` (both ends included), each
            cell's step is tried with (:mod:`~neural_ras.certification.proof.bounds`); the work grows with them a
            little.
        certificate: the values the sweep's sublevel sets are of: ``held``, the proof's own held-step programme
            (:mod:`~neural_ras.certification.proof.held_values`), or ``grid``, robust mode's grid values.
    """

    control_levels: int = 5
    float_margin: float = 1e-9
    refine: int = 1
    held_cells: float = 4.0
    im_refine: int = 1
    im_rounds: int = 200
    split: int = 1
    enclosure_steps: int = 8
    multipliers: int = 5
    certificate: str = "held"

    def __post_init__(self) -> None:
        check_number("proof.control_levels", self.control_levels, minimum=2, integer=True)
        check_number("proof.float_margin", self.float_margin, minimum=0, strict_minimum=True, maximum=1e-3)
        check_number("proof.refine", self.refine, minimum=1, integer=True)
        check_number("proof.held_cells", self.held_cells, minimum=0, strict_minimum=True, maximum=8)
        check_number("proof.im_refine", self.im_refine, minimum=1, integer=True)
        check_number("proof.im_rounds", self.im_rounds, minimum=1, integer=True)
        check_number("proof.split", self.split, minimum=1, integer=True, maximum=16)
        check_number("proof.enclosure_steps", self.enclosure_steps, minimum=1, integer=True, maximum=64)
        check_number("proof.multipliers", self.multipliers, minimum=2, integer=True, maximum=64)
        if self.certificate not in CERTIFICATES:
            raise ValueError(f"proof.certificate must be one of {list(CERTIFICATES)}, got {self.certificate!r}")

    def multiplier_values(self) -> Tensor:
        """``(multipliers,)`` float64: the multipliers, ``0`` to ``1``."""
        return torch.linspace(0.0, 1.0, self.multipliers, dtype=torch.float64)

    def to_json(self) -> dict[str, Any]:
        """The settings as a JSON-ready dict."""
        return dataclasses.asdict(self)
