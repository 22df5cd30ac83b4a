"""The grid cross-checks of a certified run: reach, avoid and the finish rule's, each a
:class:`~neural_ras.propagation.StepCheck` that :func:`~neural_ras.propagation.propagate` runs at
the start of every step (see :mod:`neural_ras.certification` for what each confirms)."""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence

import torch
from torch import Tensor

from neural_ras.acs import row_dot
from neural_ras.certification.settings import CertificationSettings
from neural_ras.domain import StencilCache
from neural_ras.grid.value_function import GridValueFunction
from neural_ras.problem import Problem
from neural_ras.propagation import RASStepper, Reason, StepCheck, compute_im_level
from neural_ras.propagation.modes import Mode, PaperMode
from neural_ras.value import ValueName

GRID_REASONS: tuple[Reason, ...] = (Reason.GRID_REACH, Reason.GRID_AVOID, Reason.GRID_STABILIZE)


def value_and_tolerance(
    value_function: GridValueFunction,
    states: Tensor,
    t: float,
    settings: CertificationSettings,
    stencils: StencilCache | None = None,
) -> tuple[Tensor, Tensor]:
    """``(V(x, t), tol(x))`` from one :meth:`~GridValueFunction.evaluate`, with
    ``tol(x) = cells * sum_d |dV/dx_d(x)| h_d + abs_tol``: ``(N, n)`` -> ``(N,)``, ``(N,)`` (NaN off the grid;
    ``stencils``: the caller's stencil cache for the states)."""
    values, grad, _ = value_function.evaluate(states, t, stencils)
    spacing = torch.tensor(value_function.grid.spacings, dtype=grad.dtype, device=grad.device)
    return values, settings.cells * row_dot(grad.abs(), spacing) + settings.abs_tol


def confirmed(
    value_function: GridValueFunction,
    states: Tensor,
    t: float,
    level: float,
    settings: CertificationSettings,
    stencils: StencilCache | None = None,
) -> Tensor:
    """Whether the grid confirms ``V(x, t) <= level`` within the tolerance: ``(N,)`` bool (False off the grid)."""
    values, tol = value_and_tolerance(value_function, states, t, settings, stencils)
    return (values <= level + tol).to(states.device)


def _unconfirmed_in_windows(
    values: Mapping[str, GridValueFunction],
    name_of: Callable[[int], str],
    window_steps: Sequence[int],
    stepper: RASStepper,
    states: Tensor,
    step: int,
    settings: CertificationSettings,
) -> Tensor:
    """``(N,)`` bool: states where some window ``i`` holding ``step`` (its deadline included, steps
    ``window_steps``) has the grid's value ``name_of(i)``, read at its value time, not confirmed ``<= 0``."""
    bad = torch.zeros(states.shape[0], dtype=torch.bool, device=states.device)
    s = step * stepper.delta
    for i in range(1, len(window_steps)):
        if window_steps[i - 1] <= step <= window_steps[i]:
            name = name_of(i)
            bad |= ~confirmed(values[name], states, stepper.problem.value_time(name, s), 0.0, settings,
                              stepper.stencils)
    return bad


class GridReachCheck:
    """``V_{r,i}(x(s), s - t_{r,i}) <= tol`` for every target ``i`` whose window (deadline included) holds
    ``s``, ``V`` the value the run's mode leads the window with (reach values in paper mode, chained values
    in robust mode), and the mode's finish value (if any) over its window after the last deadline."""

    reason = Reason.GRID_REACH

    def __init__(self, values: Mapping[str, GridValueFunction], settings: CertificationSettings) -> None:
        self.values = values
        self.settings = settings

    def removals(self, stepper: RASStepper, states: Tensor, step: int) -> Tensor:
        """``(N,)`` bool: the states the grid does not confirm at step ``step``."""
        mode = stepper.mode
        bad = _unconfirmed_in_windows(self.values, mode.target_value, stepper.reach_steps, stepper, states, step,
                                      self.settings)
        finish = mode.finish_value
        if finish is not None and stepper.stabilize_start <= step <= stepper.stabilize_start + stepper.budget_steps:
            t = stepper.problem.value_time(finish, step * stepper.delta)
            bad |= ~confirmed(self.values[finish], states, t, 0.0, self.settings, stepper.stencils)
        return bad


class GridAvoidCheck:
    """``V_{a,j}(x(s), s - t_{a,j}) <= tol`` while window ``j`` holds ``s``; ``V_a^inf(x(s)) <= tol`` always
    where the mode reads the avoid-forever value (robust mode's chained and finish values carry the forever
    obstacle themselves)."""

    reason = Reason.GRID_AVOID

    def __init__(self, values: Mapping[str, GridValueFunction], settings: CertificationSettings) -> None:
        self.values = values
        self.settings = settings

    def removals(self, stepper: RASStepper, states: Tensor, step: int) -> Tensor:
        """``(N,)`` bool: the states the grid does not confirm at step ``step``."""
        bad = _unconfirmed_in_windows(self.values, lambda j: str(ValueName("avoid", j)), stepper.avoid_steps, stepper,
                                      states, step, self.settings)
        if stepper.problem.forever_obstacle is not None and stepper.mode.reads_forever_avoid:
            bad |= ~confirmed(self.values["avoid_forever"], states, 0.0, 0.0, self.settings, stepper.stencils)
        return bad


def in_grid_im(rclvf: GridValueFunction, states: Tensor, im_level: float, settings: CertificationSettings) -> Tensor:
    """Whether the grid R-CLVF places ``states`` ``(N, n)`` in its ``I_M``: ``V_gamma(x) < l*_grid + tol(x)``,
    finite and below ``meta['divergence_cap']``; ``(N,)`` bool (False off the grid)."""
    cap = float(rclvf.meta.get("divergence_cap", math.inf))
    values, tol = value_and_tolerance(rclvf, states, 0.0, settings)
    return ((values < im_level + tol) & (values < cap) & torch.isfinite(values)).to(states.device)


def _stabilizing(stepper: RASStepper, step: int) -> bool:
    """Whether step ``step`` may finish states: the stabilize block, every avoid window over."""
    return step >= stepper.stabilize_start and stepper.avoid_window(step) is None


class _GridIMCheck:
    """What both finish rules' checks hold: the grid R-CLVF and the level of its ``I_M``.

    Args:
        rclvf: the grid R-CLVF.
        im_level: ``l*_grid``, the level of the grid's ``I_M``.
        settings: tolerances.
    """

    def __init__(self, rclvf: GridValueFunction, im_level: float, settings: CertificationSettings) -> None:
        self.rclvf = rclvf
        self.im_level = float(im_level)
        self.settings = settings


class GridFinishCheck(_GridIMCheck):
    """``finish = "grid"``: accept (reason ``ACCEPTED``) the states the grid places in its ``I_M``
    (:func:`in_grid_im`) at a step of the stabilize block after every avoid window.

    Must run after the reach and avoid checks (as in :func:`grid_checks`), so a state is accepted
    only at a step whose reach check (the last deadline included) and avoid check it passed.
    """

    reason = Reason.ACCEPTED

    def removals(self, stepper: RASStepper, states: Tensor, step: int) -> Tensor:
        """``(N,)`` bool: the states that finish at step ``step``."""
        if not _stabilizing(stepper, step):
            return torch.zeros(states.shape[0], dtype=torch.bool, device=states.device)
        return in_grid_im(self.rclvf, states, self.im_level, self.settings)


class GridStabilizeCheck(_GridIMCheck):
    """``finish = "neural"``: at the step the run would accept a state (neural ``V_gamma < l*``, every
    avoid window over), the grid R-CLVF must place it in the grid's ``I_M`` (:func:`in_grid_im`).

    The acceptance test repeats :func:`neural_ras.propagation.propagate`'s (the same call to the
    run's R-CLVF, so the same values), because the check runs just before it.
    """

    reason = Reason.GRID_STABILIZE

    def removals(self, stepper: RASStepper, states: Tensor, step: int) -> Tensor:
        """``(N,)`` bool: the states about to be accepted that the grid does not place in its ``I_M``."""
        if not _stabilizing(stepper, step):
            return torch.zeros(states.shape[0], dtype=torch.bool, device=states.device)
        finishing = stepper.values["rclvf"].value(states, 0.0) < stepper.im_level
        if not bool(finishing.any()):
            return finishing
        return finishing & ~in_grid_im(self.rclvf, states, self.im_level, self.settings).to(finishing.device)


def grid_checks(
    problem: Problem,
    grid_values: Mapping[str, GridValueFunction],
    settings: CertificationSettings | None = None,
    dtype: torch.dtype = torch.float64,
    mode: Mode | None = None,
) -> list[StepCheck]:
    """The three checks for ``propagate(..., checks=..., im_level=settings.run_im_level)``, from the grid
    values of every value ``mode`` reads (default: paper mode's): reach, avoid, and the finish rule's
    (:class:`GridFinishCheck` or :class:`GridStabilizeCheck`), in that order. ``l*_grid`` is the level the
    values carry (``mode.known_im_level``: robust mode's finish value's, the level its target was built
    at), else computed here."""
    settings = settings or CertificationSettings()
    mode = mode or PaperMode(problem)
    names = mode.value_names()
    missing = [name for name in names if name not in grid_values]
    if missing:
        raise ValueError(f"grid values {missing} are missing; got {sorted(grid_values)}, need {names}")
    for name in names:
        if getattr(grid_values[name], "grid", None) is None:
            raise ValueError(f"grid value {name!r} must be a value on a grid (a GridValueFunction), got "
                             f"{type(grid_values[name]).__name__}")
    im_level = mode.known_im_level(dict(grid_values))
    if im_level is None:
        im_level = compute_im_level(problem, grid_values["rclvf"], settings.im_refine, dtype)
    finish = GridFinishCheck if settings.finish == "grid" else GridStabilizeCheck
    return [
        GridReachCheck(grid_values, settings),
        GridAvoidCheck(grid_values, settings),
        finish(grid_values["rclvf"], im_level, settings),
    ]
