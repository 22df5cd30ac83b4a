"""The one parser of value names, and a problem's windows and value times read through it."""

from __future__ import annotations

import pytest

from neural_ras.problem import load_problem
from neural_ras.value import ValueName, value_kind


@pytest.mark.parametrize(
    ("text", "kind", "index"),
    [("reach_1", "reach", 1), ("reach_12", "reach", 12), ("avoid_3", "avoid", 3),
     ("avoid_forever", "avoid_forever", None), ("rclvf", "rclvf", None), ("reach_avoid", "reach_avoid", None)],
)
def test_names_parse_and_print_back(text, kind, index):
    name = ValueName.parse(text)
    assert (name.kind, name.index) == (kind, index)
    assert str(name) == text and value_kind(text) == kind
    assert ValueName.parse(name) is name
    assert name.stationary == (kind in ("avoid_forever", "rclvf"))


@pytest.mark.parametrize(
    "text", ["reach", "reach_0", "reach_01", "reach_x", "avoid_", "rclvf_1", "Reach_1", "obstacle_1"]
)
def test_bad_names_are_refused_with_the_expected_forms(text):
    with pytest.raises(ValueError, match=rf"unknown value name '{text}'; expected reach_<i>"):
        ValueName.parse(text)


def test_a_problem_names_its_values_windows_and_value_times():
    """DI problem 2: target 1 in [0, 1], target 2 in [1, 2]; a reach value is read at s - deadline."""
    problem = load_problem("paper_di2", {"shape": [21, 21]})
    assert problem.value_names() == ["reach_1", "reach_2", "avoid_forever", "rclvf"]
    assert problem.value_window("reach_2") == (1.0, 2.0)
    assert problem.value_window("rclvf") is None
    assert problem.value_time("reach_2", 1.25) == pytest.approx(-0.75)
    assert problem.value_time("reach_1", 0.0) == pytest.approx(-1.0)
    assert problem.value_time("avoid_forever", 7.0) == 0.0
    with pytest.raises(ValueError, match="unknown value 'reach_3' for problem 'paper_di2'"):
        problem.value_window("reach_3")
    with pytest.raises(ValueError, match="unknown value 'avoid_1' for problem 'paper_di2'"):
        problem.check_value_name("avoid_1")
