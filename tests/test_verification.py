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
