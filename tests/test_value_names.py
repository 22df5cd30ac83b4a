"""The one parser of value names, and a problem's windows and value times read through it."""

from __future__ import annotations

import pytest

from neural_ras.problem import load_problem
from neural_ras.propagation.modes import PaperMode, RobustMode, resolve_mode
from neural_ras.value import ValueName


@pytest.mark.parametrize(
    ("text", "family", "index"),
    [("reach_1", "reach", 1), ("reach_12", "reach", 12), ("avoid_3", "avoid", 3), ("chain_2", "chain", 2),
     ("avoid_forever", "avoid_forever", None), ("rclvf", "rclvf", None), ("reach_avoid", "reach_avoid", None),
     ("finish", "finish", None)],
)
def test_names_parse_and_print_back(text, family, index):
    name = ValueName.parse(text)
    assert (name.family, name.index) == (family, index)
    assert str(name) == text
    assert ValueName.parse(name) is name
    assert name.stationary == (family in ("avoid_forever", "rclvf"))


@pytest.mark.parametrize(
    "text",
    ["reach", "reach_0", "reach_01", "reach_x", "avoid_", "rclvf_1", "Reach_1", "obstacle_1", "chain", "finish_1"],
)
def test_bad_names_are_refused_with_the_expected_forms(text):
    with pytest.raises(ValueError, match=rf"unknown value name '{text}'; expected reach_<i>"):
        ValueName.parse(text)


def test_a_problem_names_its_values_windows_and_value_times():
    """DI problem 2: target 1 in [0, 1], target 2 in [1, 2]; a reach value is read at s - deadline."""
    problem = load_problem("paper_di2", {"shape": [21, 21]})
    assert PaperMode(problem).value_names() == ["reach_1", "reach_2", "avoid_forever", "rclvf"]
    assert problem.all_value_names() == ["reach_1", "reach_2", "avoid_forever", "rclvf", "chain_1", "chain_2",
                                         "finish"]
    assert problem.value_window("reach_2") == (1.0, 2.0)
    assert problem.value_window("rclvf") is None
    assert problem.value_time("reach_2", 1.25) == pytest.approx(-0.75)
    assert problem.value_time("reach_1", 0.0) == pytest.approx(-1.0)
    assert problem.value_time("avoid_forever", 7.0) == 0.0
    with pytest.raises(ValueError, match="unknown value 'reach_3' for problem 'paper_di2'"):
        problem.value_window("reach_3")
    with pytest.raises(ValueError, match="unknown value 'avoid_1' for problem 'paper_di2'"):
        problem.check_value_name("avoid_1")


def test_robust_mode_names_the_chained_and_finish_values():
    """Robust mode reads target i's chained value in target i's window and the finish value in the
    ``finish_horizon`` seconds after the last deadline; with a forever obstacle both are reach-avoid values."""
    problem = load_problem("paper_di2", {"shape": [21, 21]})
    assert RobustMode(problem).value_names() == ["chain_1", "chain_2", "finish", "rclvf"]
    assert PaperMode(problem).value_names() == ["reach_1", "reach_2", "avoid_forever", "rclvf"]
    assert RobustMode(problem).target_value(2) == "chain_2" and RobustMode(problem).finish_value == "finish"
    assert PaperMode(problem).target_value(2) == "reach_2" and PaperMode(problem).finish_value is None
    assert problem.value_window("chain_2") == problem.value_window("reach_2") == (1.0, 2.0)
    assert problem.value_window("finish") == (2.0, 2.0 + problem.finish_horizon)
    assert problem.value_time("finish", 3.0) == pytest.approx(1.0 - problem.finish_horizon)
    assert problem.value_kind("chain_1") == problem.value_kind("finish") == "reach_avoid"
    assert problem.value_kind("reach_1") == "reach" and problem.value_kind("rclvf") == "rclvf"
    cart = load_problem("cart1d", {"shape": [21]})
    assert cart.forever_obstacle is None
    assert cart.value_kind("chain_1") == "reach_avoid", "the grid's edge strip is the obstacle"
    with pytest.raises(ValueError, match="unknown mode 'fast'"):
        resolve_mode("fast", problem)
    assert resolve_mode("auto", problem).name == "paper"  # no disturbance input
    assert resolve_mode("auto", load_problem("paper_di3", {"shape": [21, 21]})).name == "robust"
