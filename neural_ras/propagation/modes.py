"""What a mode of Algorithm 1 is: the values it reads, the value that leads each phase and its budget,
the default step and sampling, whether held-step margins apply, whether it is proven instead (:class:`Mode`,
:class:`PaperMode`, :class:`RobustMode`, :class:`SoundMode`), and :func:`resolve_mode`, the one place a mode's
name is read.

Phases: target ``i``'s window ``[t_{r,i-1}, t_{r,i})`` is led by :meth:`Mode.target_value` ``(i)``; the
stabilize-avoid block after the last deadline by the mode's :attr:`Mode.finish_value` for the first
:meth:`Mode.stabilize_budget` seconds (robust mode: ``finish``, which reaches ``I_M`` within
``finish_horizon``), else by the R-CLVF's stabilize half-space (paper mode throughout the block; robust
mode only in a closed loop that goes on past the finish window). A state is accepted when it enters
``I_M`` after every task, and a mode without a finish value removes the states still outside once the
budget is spent.

- **paper**: the paper's Algorithm 1 as written: reach tubes ``reach_i``, the windowed avoid values, the
  avoid-forever value's half-space beside them, the R-CLVF's stabilize half-space for at most
  ``stabilize_budget`` seconds; step ``frame_dt``; a random control (``uniform``).
- **robust**: each target's window reads its chained value ``chain_i`` and the finish window ``finish``
  (:mod:`neural_ras.chaining`; both reach-avoid values against the forever obstacle, so no avoid-forever
  half-space), beside the windowed avoid values; every grid half-space tightened by its held-step
  margin (:mod:`neural_ras.acs.held_step`); step ``frame_dt / k`` (:func:`held_step_divisions`); the
  value-optimal control (deterministic, so the set does not depend on a seed), and always in the
  finish window; the falsification gate re-runs the accepted set.
- **sound**: robust mode's values, proven instead of propagated and gated: a sublevel-set certificate swept
  backwards over held steps proves every accepted state's controller (a table of held controls per cell and
  step) for every disturbance signal in the box (:mod:`neural_ras.certification.proof`); Algorithm 1 does
  not run (:attr:`Mode.proves`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar, Protocol

import torch

from neural_ras.acs.held_step import step_cells
from neural_ras.acs.settings import ACSSettings
from neural_ras.problem import Problem

HELD_STEP_CELLS = 2.0
"""Robust mode's default sample-and-hold step moves a state at most this many grid cells along every
dimension (:func:`held_step_divisions`)."""
AUTO = "auto"
"""The mode name that :func:`resolve_mode` resolves from the problem (:func:`auto_mode_name`)."""


def held_step_divisions(problem: Problem, step: float) -> int:
    """The smallest ``k >= 1`` with which a held step of ``step / k`` seconds moves a state at most
    :data:`HELD_STEP_CELLS` grid cells along every dimension (the dynamics' speed bound over the grid's
    nodes times the step, over the spacing). The held-step margin's second-order part grows with the
    square of the distance a step covers, against a slack that grows only as ``1 / step``."""
    speed = problem.dynamics.max_speed(problem.grid.states(dtype=torch.float64))
    return max(1, math.ceil(max(step_cells(problem.grid, speed, step)) / HELD_STEP_CELLS - 1e-9))


class Mode(Protocol):
    """A mode of Algorithm 1 on one problem (see the module docstring).

    Attributes:
        name: the mode's name in settings and reports.
        problem: the problem it runs on.
        finish_value: the value that leads the stabilize-avoid block for its budget (None: the R-CLVF's
            stabilize half-space leads it).
        reads_forever_avoid: whether the avoid-forever value's half-space is intersected at every step (a
            mode whose leading values avoid the forever obstacle themselves does not read it).
        gated: whether the falsification gate re-runs the accepted set (:mod:`neural_ras.certification.gate`).
        proves: whether the set is proven (:mod:`neural_ras.certification.proof`) instead of propagated.
        guarantee: what an accepted state's run passed, in words (for the certificate).
    """

    name: ClassVar[str]
    problem: Problem
    finish_value: ClassVar[str | None]
    reads_forever_avoid: ClassVar[bool]
    gated: ClassVar[bool]
    proves: ClassVar[bool]
    guarantee: ClassVar[str]

    def value_names(self) -> list[str]:
        """The values a run reads, in the order of the output files."""
        ...

    def target_value(self, i: int) -> str:
        """The value that leads target ``i``'s window (1-based)."""
        ...

    def delta(self, requested: float | None) -> float:
        """The sample-and-hold step: ``requested``, or the mode's default when None."""
        ...

    def sampling(self, requested: str) -> str:
        """The control sampling policy: ``requested``, with ``auto`` resolved to the mode's default."""
        ...

    def step_sampling(self, policy: str, stabilize_block: bool) -> str:
        """The policy of one step: ``policy``, or what the mode uses instead in the stabilize block."""
        ...

    def stabilize_budget(self, requested: float) -> float:
        """Seconds after the last deadline a state has to enter ``I_M`` (``requested``: the settings'
        ``stabilize_budget``)."""
        ...

    def held_step_margins(self, acs: ACSSettings) -> bool:
        """Whether grid half-spaces are tightened by their held-step margins."""
        ...

    def known_im_level(self, values: dict[str, Any]) -> float | None:
        """``I_M``'s level when the values already carry it (None: computed from the R-CLVF)."""
        ...


def _window_names(problem: Problem, family: str) -> list[str]:
    return [f"{family}_{i}" for i in range(1, problem.num_targets + 1)]


def _avoid_names(problem: Problem) -> list[str]:
    return [f"avoid_{j}" for j in range(1, problem.num_obstacles + 1)]


@dataclass(frozen=True)
class PaperMode:
    """The paper's Algorithm 1 as written (see the module docstring)."""

    problem: Problem
    name: ClassVar[str] = "paper"
    finish_value: ClassVar[str | None] = None
    reads_forever_avoid: ClassVar[bool] = True
    gated: ClassVar[bool] = False
    proves: ClassVar[bool] = False
    guarantee: ClassVar[str] = ("Algorithm 1 as in the paper (one trajectory under the worst case of the value "
                                "in charge)")

    def value_names(self) -> list[str]:
        """``reach_i``, ``avoid_j``, ``avoid_forever`` (with a forever obstacle), ``rclvf``."""
        forever = ["avoid_forever"] if self.problem.forever_obstacle is not None else []
        return [*_window_names(self.problem, "reach"), *_avoid_names(self.problem), *forever, "rclvf"]

    def target_value(self, i: int) -> str:
        """``reach_i``."""
        return f"reach_{i}"

    def delta(self, requested: float | None) -> float:
        """``requested``, else the problem's ``frame_dt``."""
        return float(self.problem.frame_dt if requested is None else requested)

    def sampling(self, requested: str) -> str:
        """``uniform`` (the paper's random control) for ``auto``."""
        return "uniform" if requested == AUTO else requested

    def step_sampling(self, policy: str, stabilize_block: bool) -> str:
        """``policy`` at every step."""
        return policy

    def stabilize_budget(self, requested: float) -> float:
        """``requested``: the stabilize block's budget is a setting."""
        return float(requested)

    def held_step_margins(self, acs: ACSSettings) -> bool:
        """Never: the paper's half-spaces hold at the step's start."""
        return False

    def known_im_level(self, values: dict[str, Any]) -> float | None:
        """None: computed from the R-CLVF."""
        return None


@dataclass(frozen=True)
class RobustMode:
    """Chained values, held-step margins and the gate, so an accepted state's controller completes the
    task under every disturbance signal up to the values' numerical error (see the module docstring)."""

    problem: Problem
    name: ClassVar[str] = "robust"
    finish_value: ClassVar[str | None] = "finish"
    reads_forever_avoid: ClassVar[bool] = False
    gated: ClassVar[bool] = True
    proves: ClassVar[bool] = False
    guarantee: ClassVar[str] = "Algorithm 1 with the chained and finish values (neural_ras.chaining)"

    def value_names(self) -> list[str]:
        """``chain_i``, ``finish``, ``avoid_j``, ``rclvf`` (the chained values carry the forever obstacle)."""
        return [*_window_names(self.problem, "chain"), "finish", *_avoid_names(self.problem), "rclvf"]

    def target_value(self, i: int) -> str:
        """``chain_i``."""
        return f"chain_{i}"

    def delta(self, requested: float | None) -> float:
        """``requested``, else ``frame_dt / k`` with ``k`` from :func:`held_step_divisions`."""
        if requested is not None:
            return float(requested)
        frame = float(self.problem.frame_dt)
        return frame / held_step_divisions(self.problem, frame)

    def sampling(self, requested: str) -> str:
        """``value_optimal`` for ``auto``: the leading (chained) value's best control within the ACS keeps
        each state as deep inside its tube as the other constraints allow, instead of letting it ride the
        tube's zero level where the values' numerical error decides (BENCHMARKS.md, "Robust mode")."""
        return "value_optimal" if requested == AUTO else requested

    def step_sampling(self, policy: str, stabilize_block: bool) -> str:
        """``value_optimal`` in the stabilize block: the finish value's best control heads for the depth of
        ``I_M`` at once, where a random one lets the state ride the value's zero level to the end of the
        window and arrive, if at all, on the target's edge; ``policy`` before."""
        return "value_optimal" if stabilize_block else policy

    def stabilize_budget(self, requested: float) -> float:
        """The problem's ``finish_horizon`` (the finish value's window)."""
        return float(self.problem.finish_horizon)

    def held_step_margins(self, acs: ACSSettings) -> bool:
        """As ``acs.held_step_margins`` says (on by default)."""
        return bool(acs.held_step_margins)

    def known_im_level(self, values: dict[str, Any]) -> float | None:
        """The level the finish value's target was built at (its ``meta['im_level']``)."""
        finish = values.get("finish")
        return None if finish is None else finish.meta.get("im_level")


@dataclass(frozen=True)
class SoundMode(RobustMode):
    """Robust mode's values proven for every disturbance signal (see the module docstring): the values and
    windows are robust mode's, the set and its controller come from the proof."""

    name: ClassVar[str] = "sound"
    gated: ClassVar[bool] = False
    proves: ClassVar[bool] = True
    guarantee: ClassVar[str] = ("a proof: a sublevel-set certificate of the chained and finish values and of I_M, "
                                "swept backwards over held steps (neural_ras.certification.proof)")


MODES: dict[str, type[PaperMode] | type[RobustMode]] = {"paper": PaperMode, "robust": RobustMode, "sound": SoundMode}
"""The modes by name."""
MODE_NAMES: tuple[str, ...] = (AUTO, *MODES)
"""What a mode setting may say."""


def auto_mode_name(problem: Problem) -> str:
    """What ``auto`` means for ``problem``: ``robust`` with a disturbance input, ``paper`` without one (then
    the one trajectory Algorithm 1 checks is the only one, so paper mode already certifies it)."""
    return "robust" if problem.dynamics.disturbance_dim > 0 else "paper"


def resolve_mode(name: str, problem: Problem) -> Mode:
    """The mode object of ``name`` (one of :data:`MODE_NAMES`) on ``problem``."""
    if name not in MODE_NAMES:
        raise ValueError(f"unknown mode {name!r}; expected one of {list(MODE_NAMES)}")
    return MODES[auto_mode_name(problem) if name == AUTO else name](problem)


def value_names_of(problem: Problem, names: tuple[str, ...] | list[str]) -> list[str]:
    """The values of every mode in ``names``, each once, in that order."""
    return list(dict.fromkeys(value for name in names for value in resolve_mode(name, problem).value_names()))
