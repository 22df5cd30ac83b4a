"""Neural-vs-grid metrics against hand-computable cases."""

from __future__ import annotations

import json
import math
from typing import ClassVar

import pytest
import torch

from neural_ras.domain import Grid
from neural_ras.metrics import (
    GridReference,
    compare_on_reference,
    compare_values,
    reference_from_value_function,
    slice_times,
)


def test_interval_sets_give_exact_iou_and_false_shares():
    x = torch.linspace(-1, 1, 2001, dtype=torch.float64)
    reference = x.abs() - 0.5  # inside: |x| <= 0.5 (1001 nodes)
    shifted = (x - 0.1).abs() - 0.5  # inside: -0.4 <= x <= 0.6
    m = compare_values(shifted, reference)
    inter, union = 901, 1101
    assert m.iou == pytest.approx(inter / union)
    assert m.false_safe == pytest.approx(100 / 2001)
    assert m.false_unsafe == pytest.approx(100 / 2001)
    assert m.sign_agreement == pytest.approx(1 - 200 / 2001)
    assert m.max_abs_error == pytest.approx(0.1, abs=1e-12)
    assert m.max_error_band == pytest.approx(0.1, abs=1e-12)
    assert m.mse > 0


def test_identical_values_are_perfect_and_nonfinite_reference_is_outside():
    ref = torch.tensor([-1.0, 0.5, math.inf, math.nan], dtype=torch.float64)
    m = compare_values(ref.clone(), ref)
    assert m.iou == 1.0 and m.false_safe == 0.0 and m.mse == 0.0
    claims = torch.tensor([-1.0, 0.5, -0.2, -0.3], dtype=torch.float64)
    m = compare_values(claims, ref)
    assert m.false_safe == pytest.approx(0.5)  # the two undefined (outside D_gamma) nodes
    assert m.max_abs_error == 0.0  # errors only where both are finite


def test_shape_mismatch_is_rejected():
    with pytest.raises(ValueError, match="differ in shape"):
        compare_values(torch.zeros(3), torch.zeros(4))


class _Shifted:
    """A value function ``|x| - 0.5 - 0.1 t`` (time-dependent) for the protocol path."""

    kind = "reach"
    horizon = 1.0
    meta: ClassVar[dict] = {"name": "shifted"}

    def __init__(self, shift: float) -> None:
        self.shift = shift

    def value(self, states, t):
        return states.norm(dim=-1) - 0.5 + self.shift - 0.1 * t


def test_report_slices_summary_and_json():
    grid = Grid((-1.0, -1.0), (1.0, 1.0), (41, 41))
    times = slice_times(1.0, 3)
    assert times == [-1.0, -0.5, 0.0]
    ref = reference_from_value_function(_Shifted(0.0), grid, times)
    report = compare_on_reference(_Shifted(0.0), ref)
    assert report.summary()["iou"] == 1.0 and len(report.slices) == 3
    report = compare_on_reference(_Shifted(0.05), ref)
    summary = report.summary()
    assert summary["iou"] < 1.0 and summary["false_unsafe"] > 0 and summary["false_safe"] == 0
    data = json.loads(json.dumps(report.to_json(), allow_nan=False))
    assert data["summary"]["iou"] == pytest.approx(summary["iou"]) and len(data["slices"]) == 3
    with pytest.raises(ValueError, match="must be"):
        GridReference("bad", grid, [0.0], torch.zeros(2, 41, 41))


def test_converged_slices():
    assert slice_times(math.inf, 5) == [0.0]
    with pytest.raises(ValueError, match="count must be >= 1"):
        slice_times(1.0, 0)


class _Distance:
    """An R-CLVF stand-in ``||x - p|| - a + shift`` (converged, no cap) for the own-``I_M`` comparison."""

    kind = "rclvf"
    horizon = math.inf

    def __init__(self, shift: float, a: float = 0.2) -> None:
        self.shift, self.a = shift, a
        self.meta = {"name": "rclvf", "a": a}

    def value(self, states, t):
        return states.norm(dim=-1) - self.a + self.shift


def _di3_reference() -> tuple[object, GridReference]:
    """``paper_di3`` on a 41^2 grid (forever obstacle: the disc of radius 0.5 about (0, 1), so the I_M level of
    ``||x|| - a`` is ``0.5 - a``) and the reference sampled from ``_Distance(0)`` at that level."""
    import dataclasses

    from neural_ras.problem import load_problem

    problem = load_problem("paper_di3")
    problem = dataclasses.replace(problem, grid=Grid(problem.grid.lo, problem.grid.hi, (41, 41)))
    return problem, reference_from_value_function(_Distance(0.0), problem.grid, [0.0], level=0.5 - 0.2)


def test_own_im_level_follows_the_value_and_its_set_is_compared_with_the_grids():
    from neural_ras.workflows.references import with_own_im

    problem, reference = _di3_reference()
    shifted = _Distance(0.05)
    report = with_own_im(problem, shifted, reference, compare_on_reference(shifted, reference))
    assert report.summary()["iou"] < 0.95  # at the grid's level the shifted set is smaller ...
    assert report.own_im.level == pytest.approx(0.3 + 0.05, abs=1e-12)  # ... its own level moves with it
    own = report.own_im.metrics
    assert own.iou == 1.0 and own.false_safe == 0.0 and own.false_unsafe == 0.0  # ... and its own set is the grid's
    data = json.loads(json.dumps(report.to_json(), allow_nan=False))
    assert data["own_im"]["level"] == pytest.approx(0.35) and data["own_im"]["iou"] == 1.0


def test_own_im_is_reported_missing_when_the_srcis_meets_the_obstacle():
    from neural_ras.workflows.references import with_own_im

    problem, reference = _di3_reference()
    low = _Distance(-0.6)  # {V <= 0} is the disc of radius 0.8 about the POI: it reaches into the obstacle
    report = with_own_im(problem, low, reference, compare_on_reference(low, reference))
    assert report.own_im.level is None and report.own_im.metrics is None and "SRCIS" in report.own_im.reason
    not_rclvf = _Shifted(0.0)
    plain = compare_on_reference(not_rclvf, reference_from_value_function(not_rclvf, reference.grid, [0.0]))
    assert with_own_im(problem, not_rclvf, reference, plain).own_im is None
