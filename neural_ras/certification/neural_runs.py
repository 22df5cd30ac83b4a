"""What the neural runs of a certification change, and the certified run itself (:func:`certified_run`).

:func:`certified_run` runs :func:`~neural_ras.certification.certify.certify` (neural ACSs, every state
cross-checked against the grid values) and, with ``compare_grid``, the grid-only Algorithm 1 on the
same candidates for the overlap figures. Two options shape the neural runs' path; neither decides
membership, so both are sound for any value:

* Neural stabilize rate (:func:`neural_problem`). The stabilize ACS demands ``dV_gamma/ds <
  -hat_gamma V_gamma`` of the neural R-CLVF, whose gradient is off by its error, so the ACS can be
  empty where the grid's has slack. The neural runs may therefore demand the slower rate
  ``stabilize_rate * hat_gamma`` (``stabilize_rate >= 0``: 1 is the problem's rate, 0 still demands a
  strict decrease). The rate only shapes the path into ``I_M``; a state is accepted only where the
  grid places it in the grid's ``I_M`` (whose invariance under the grid's stabilize ACS at the
  problem's ``hat_gamma`` is what the RAS set rests on), after passing Algorithm 1's real target and
  obstacle checks and the grid reach and avoid checks on the way.
* Neural sampling buffer (:class:`NeuralMargin`). A network's zero level set and gradient are off by
  up to its value error, so a trajectory that rides the network's level set (uniform sampling drives
  interior states to the band and along it) leaves the true tube or runs its own ACS empty near the
  deadline. The neural runs therefore keep a buffer: ``band_lower = sample_margin = K`` (in units of
  the step bound ``w``, see :class:`~neural_ras.acs.ACSSettings`), so that sampling aims ``K w`` inside
  the network's level set where it can and falls back to the value-optimal control where it cannot.
  ``K = factor * max |V_net - V_grid| / w_net`` over the nodes of the verification band ``|V_grid| <
  band`` (every banded value, ``slices`` value times per window); with ``factor = 1`` the buffer
  covers the networks' worst value error there. Which states have an empty ACS (the RAS membership)
  is decided by the untightened ACS.

BENCHMARKS.md ("Neural RAS sets") has the measurements behind both.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

from neural_ras.acs import BANDED_KINDS, dynamics_terms, step_change_bound
from neural_ras.certification.certify import CertifiedRAS, certify
from neural_ras.certification.settings import CertificationSettings, NeuralRunSettings
from neural_ras.grid.settings import SolverSettings
from neural_ras.grid.value_function import GridValueFunction
from neural_ras.ground_truth import solve_value
from neural_ras.io import json_ready
from neural_ras.metrics import ERROR_BAND
from neural_ras.neural.value_function import NeuralValueFunction
from neural_ras.problem import Problem
from neural_ras.propagation import PropagationSettings, propagate
from neural_ras.propagation.modes import PaperMode, resolve_mode
from neural_ras.value import ValueFunction


@dataclass(frozen=True)
class NeuralMargin:
    """The sampling buffer of the neural ACSs (see the module docstring).

    Attributes:
        factor: ``K = factor * max(error_ratio.values())``.
        band: the verification band ``|V_grid| < band`` the error is measured on.
        error_ratio: per banded value, ``max |V_net - V_grid| / w_net`` on the band.
        margin: ``K``, in units of the step bound ``w``.
    """

    factor: float
    band: float
    error_ratio: dict[str, float]
    margin: float

    def apply(self, settings: PropagationSettings) -> PropagationSettings:
        """``settings`` with ``band_lower`` and ``sample_margin`` raised to at least ``K``."""
        acs = dataclasses.replace(
            settings.acs,
            band_lower=max(settings.acs.band_lower, self.margin),
            sample_margin=max(settings.acs.sample_margin, self.margin),
        )
        return dataclasses.replace(settings, acs=acs)

    def to_json(self) -> dict[str, Any]:
        """The buffer as a JSON-ready dict."""
        return json_ready(dataclasses.asdict(self))


def _window_times(problem: Problem, name: str, slices: int) -> list[float]:
    """``slices`` value times spanning the window in which Algorithm 1 reads value ``name`` (``[0]`` for
    a stationary value)."""
    window = problem.value_window(name)
    if window is None:
        return [0.0]
    horizon = window[1] - window[0]
    return [-horizon * k / (slices - 1) for k in range(slices)]


def neural_error_ratio(
    problem: Problem,
    neural_values: Mapping[str, ValueFunction],
    grid_values: Mapping[str, GridValueFunction],
    delta: float,
    *,
    band: float = ERROR_BAND,
    slices: int = 11,
    max_nodes: int = 40000,
    names: Sequence[str] | None = None,
) -> dict[str, float]:
    """``max |V_net - V_grid| / w_net`` over the grid nodes in ``|V_grid| < band`` (every
    ``stride``-th node per dim so at most about ``max_nodes``), per banded value of the problem,
    at ``slices`` value times of its window; ``w_net = delta * (|dV/dx| . alpha + |dV/dt|)`` from
    the network (what its ACS uses). 0 for a value with no node in the band. ``names``: the values
    compared (default: paper mode's)."""
    if not (band > 0 and slices >= 2 and max_nodes >= 1 and delta > 0):
        raise ValueError(f"need band > 0, slices >= 2, max_nodes >= 1, delta > 0; got {band}, {slices}, "
                         f"{max_nodes}, {delta}")
    grid = problem.grid
    stride = max(1, math.ceil((math.prod(grid.shape) / max_nodes) ** (1.0 / grid.ndim)))
    nodes = grid.states(torch.float64)[tuple(slice(None, None, stride) for _ in grid.shape)]
    nodes = nodes.reshape(-1, grid.ndim)
    out: dict[str, float] = {}
    for name in names if names is not None else PaperMode(problem).value_names():
        if neural_values[name].kind not in BANDED_KINDS:
            continue
        worst = 0.0
        for t in _window_times(problem, name, slices):
            reference = grid_values[name].value(nodes, t)
            near = torch.isfinite(reference) & (reference.abs() < band)
            if not bool(near.any()):
                continue
            x = nodes[near]
            values, grad_x, grad_t = neural_values[name].evaluate(x, t)
            width = step_change_bound(dynamics_terms(problem.dynamics, x), grad_x.to(x), grad_t.to(x), delta)
            error = (values.to(x) - reference[near]).abs()
            worst = max(worst, float((error / width.clamp_min(1e-12)).max()))
        out[name] = worst
    return out


def rclvf_at_network_offset(
    problem: Problem,
    grid_values: Mapping[str, GridValueFunction],
    neural_values: Mapping[str, NeuralValueFunction],
    settings: SolverSettings,
) -> dict[str, GridValueFunction]:
    """``grid_values`` with the grid R-CLVF solved again (on its grid, with ``settings``) at the offset
    ``a`` of the network's when the two differ by more than 1e-9, so that they compare one function.

    ``h = ||x - p|| - a``: R-CLVFs of two offsets differ by about the offsets' difference everywhere,
    and so do their ``I_M`` levels, which makes a sublevel-set comparison at one level meaningless.
    A network keeps the offset of the reference it was trained against (``neural-ras-train``), which a
    grid of another resolution need not share.
    """
    out = dict(grid_values)
    if "rclvf" not in grid_values or "rclvf" not in neural_values:
        return out
    offset = float(neural_values["rclvf"].spec.offset)
    grid_offset = grid_values["rclvf"].meta.get("a")
    if grid_offset is None or abs(float(grid_offset) - offset) <= 1e-9:
        return out
    rclvf_problem = dataclasses.replace(problem, grid=grid_values["rclvf"].grid, rclvf_offset=offset)
    out["rclvf"] = solve_value(rclvf_problem, "rclvf", settings)
    return out


def neural_margin(
    problem: Problem,
    neural_values: Mapping[str, ValueFunction],
    grid_values: Mapping[str, GridValueFunction],
    settings: PropagationSettings,
    *,
    factor: float = 1.0,
    band: float = ERROR_BAND,
) -> NeuralMargin:
    """The :class:`NeuralMargin` of these networks against these grid values (at ``settings``' step)."""
    if not (math.isfinite(factor) and factor >= 0):
        raise ValueError(f"the neural margin factor must be a finite number >= 0, got {factor!r}")
    mode = resolve_mode(settings.mode, problem)
    ratio = neural_error_ratio(problem, neural_values, grid_values, mode.delta(settings.delta), band=band,
                               names=mode.value_names())
    return NeuralMargin(float(factor), float(band), ratio, factor * max(ratio.values(), default=0.0))


def margin_of(
    problem: Problem,
    neural_values: Mapping[str, NeuralValueFunction],
    grid_values: Mapping[str, GridValueFunction],
    settings: PropagationSettings,
    options: NeuralRunSettings,
) -> NeuralMargin | None:
    """The sampling buffer ``options`` ask for (None where ``margin_factor`` is None)."""
    if options.margin_factor is None:
        return None
    return neural_margin(problem, neural_values, grid_values, settings, factor=float(options.margin_factor),
                         band=float(options.margin_band))


def neural_problem(problem: Problem, stabilize_rate: float) -> Problem:
    """``problem`` for the neural runs: ``hat_gamma`` scaled by ``stabilize_rate`` (finite, ``>= 0``;
    see the module docstring), everything else unchanged."""
    if not (math.isfinite(stabilize_rate) and stabilize_rate >= 0):
        raise ValueError(f"the neural stabilize rate must be a finite number >= 0, got {stabilize_rate!r}")
    return dataclasses.replace(problem, hat_gamma=stabilize_rate * problem.hat_gamma)


def certified_run(
    problem: Problem,
    neural_values: Mapping[str, NeuralValueFunction],
    grid_values: Mapping[str, GridValueFunction],
    states: Tensor,
    *,
    settings: PropagationSettings,
    certification: CertificationSettings | None = None,
    compare_grid: bool = True,
    track: Mapping[str, Sequence[float] | Tensor] | None = None,
    margin: NeuralMargin | None = None,
    stabilize_rate: float = 1.0,
) -> CertifiedRAS:
    """:func:`certify` on ``states`` (``(N, n)``), with the grid-only run for the overlap when ``compare_grid``.

    The grid-only run uses ``problem`` and ``settings``; the neural runs use
    ``neural_problem(problem, stabilize_rate)`` and ``margin.apply(settings)`` when a ``margin`` is
    given (the certified result's ``settings`` say which).
    """
    grid_result = propagate(problem, grid_values, states, settings=settings) if compare_grid else None
    neural_settings = margin.apply(settings) if margin is not None else settings
    return certify(
        neural_problem(problem, stabilize_rate), neural_values, grid_values, states, settings=neural_settings,
        certification=certification, grid_result=grid_result, track=track,
    )
