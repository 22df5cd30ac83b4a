"""Problems: the shipped configs load, and every bad input is refused with a clear message."""

from __future__ import annotations

import copy

import pytest
import torch
import yaml

from neural_ras.configs import config_dir
from neural_ras.domain import Grid
from neural_ras.problem import Problem, load_problem
from neural_ras.propagation.modes import PaperMode

SHIPPED = ["cart1d", "paper_di1", "paper_di2", "paper_di3", "paper_dubins", "paper_dubins_pi", "dubins4d"]


@pytest.fixture()
def di2_cfg() -> dict:
    with (config_dir() / "problem" / "paper_di2.yaml").open() as fh:
        return yaml.safe_load(fh)


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_problems_load(name: str) -> None:
    problem = load_problem(name)
    assert problem.name == name
    assert problem.reach_times[0] == 0.0
    assert PaperMode(problem).value_names()[-1] == "rclvf"


def test_paper_parameters() -> None:
    di3 = load_problem("paper_di3")
    assert di3.reach_times == (0.0, 1.0, 2.0)
    assert di3.dynamics.disturbance_hi == (0.2,)
    assert PaperMode(di3).value_names() == ["reach_1", "reach_2", "avoid_forever", "rclvf"]
    assert {ns.name: ns.expected for ns in di3.named_states} == {
        "paper_success": "success",
        "paper_fail_a": "failure",
        "paper_fail_b": "failure",
    }
    dubins = load_problem("paper_dubins")
    assert dubins.dynamics.control_hi == (1.0,)  # the paper's u in [-1, 1], not the code's [-pi, pi]
    assert dubins.candidate_grid().shape == (71, 71, 51)
    assert dubins.reach_horizon(2) == 8.0
    x = torch.tensor([[3.5, 3.5, 1.0]], dtype=torch.float64)
    assert dubins.poi_distance(x).item() == 0.0


def test_dubins_code_variant_differs_only_in_turn_rate_and_offset() -> None:
    paper, code = load_problem("paper_dubins"), load_problem("paper_dubins_pi")
    assert code.dynamics.control_hi == pytest.approx((torch.pi,))
    assert (paper.rclvf_offset, code.rclvf_offset) == (None, 1.2)
    x = code.grid.states(dtype=torch.float64).reshape(-1, 3)[::97]
    for field in ("reach_times", "avoid_times", "poi", "norm_dims", "gamma", "hat_gamma", "frame_dt", "grid"):
        assert getattr(paper, field) == getattr(code, field), field
    assert code.candidate_grid() == paper.candidate_grid()
    for a, b in zip(paper.targets, code.targets):
        assert torch.equal(a.target_function(x), b.target_function(x))
    assert torch.equal(paper.forever_obstacle.obstacle_function(x), code.forever_obstacle.obstacle_function(x))
    assert torch.equal(paper.dynamics.drift(x), code.dynamics.drift(x))


def test_grid_overrides_apply(di2_cfg: dict) -> None:
    problem = Problem.from_config(di2_cfg, {"shape": [41, 51], "lo": [-3.0, -2.0]})
    assert problem.grid.shape == (41, 51)
    assert problem.grid.lo == (-3.0, -2.0)
    assert problem.grid.spacings == pytest.approx((5.0 / 40, 4.0 / 50))


def _mutated(cfg: dict, path: list, value) -> dict:
    out = copy.deepcopy(cfg)
    node = out
    for key in path[:-1]:
        node = node[key]
    if value is KeyError:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return out


@pytest.mark.parametrize(
    ("path", "value", "message"),
    [
        (["reach_times"], [0.0, 2.0, 1.0], "strictly increasing"),
        (["reach_times"], [0.0, 1.0], "has 2 entries; 2 targets need 3"),
        (["reach_times"], [0.5, 1.0, 2.0], "must start at 0"),
        (["reach_times"], [], "has 0 entries"),
        (["avoid_times"], [0.0, 1.0], "1 entries|has 2 entries; 0 obstacles need 1"),
        (["poi"], [0.0, 0.0, 0.0], "poi .* has 3 entries, expected 2"),
        (["poi"], [5.0, 0.0], "outside the grid"),
        (["gamma"], 0.0, "problem.gamma must be a finite number > 0"),
        (["gamma"], -1.0, "problem.gamma must be a finite number > 0"),
        (["hat_gamma"], 0.3, "hat_gamma must satisfy"),
        (["dynamics", "system"], "quadrotor", "unknown system 'quadrotor'"),
        (["grid", "shape"], [41, 41, 41], "same length"),
        (["grid", "lo"], [2.0, -2.0], "lo 2.0 must be below hi 2.0"),
        (["targets", 1, "center"], [9.0, 9.0], "target 2 .* contains no node of the grid"),
        (["targets", 0, "dims"], [0, 5], "target 1 .* uses dims"),
        (["norm_dims"], [3], "norm_dims"),
        (["frame_dt"], 0.0, "problem.frame_dt must be a finite number > 0"),
        (["gamma"], KeyError, "lacks \\['gamma'\\]"),
        (["colour"], "blue", "unknown keys \\['colour'\\]"),
        (["named_states", "paper_success", "state"], [9.0, 0.0], "named state 'paper_success'"),
    ],
)
def test_bad_problems_raise(di2_cfg: dict, path: list, value, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        Problem.from_config(_mutated(di2_cfg, path, value))


def test_shape_mismatch_between_grid_and_dynamics(di2_cfg: dict) -> None:
    with pytest.raises(ValueError, match="grid has 3 dimensions"):
        Problem.from_config(_mutated(di2_cfg, ["grid"], {"lo": [-2, -2, -2], "hi": [2, 2, 2], "shape": [5, 5, 5]}))
    with pytest.raises(ValueError, match="periodic_dims"):
        Problem.from_config(_mutated(di2_cfg, ["grid", "periodic_dims"], [1]))


def test_candidates_must_lie_in_the_grid(di2_cfg: dict) -> None:
    cfg = _mutated(di2_cfg, ["candidates"], {"lo": [-3.0, -2.0], "hi": [2.0, 2.0], "shape": [5, 5]})
    with pytest.raises(ValueError, match="candidate grid"):
        Problem.from_config(cfg)


def test_unknown_problem_name_lists_the_shipped_ones() -> None:
    with pytest.raises(FileNotFoundError, match="paper_di1"):
        load_problem("paper_di9")


def test_grid_geometry() -> None:
    grid = Grid((-1.0, 0.0), (1.0, 6.0), (5, 6), periodic_dims=(1,))
    assert grid.spacings == pytest.approx((0.5, 1.0))
    states = grid.states()
    assert states.shape == (5, 6, 2)
    assert states[-1, -1].tolist() == [1.0, 5.0]  # periodic endpoint excluded
    wrapped = grid.wrap(torch.tensor([[0.0, 7.5], [0.0, -0.5]], dtype=torch.float64))
    assert wrapped[:, 1].tolist() == [1.5, 5.5]
    assert grid.contains(torch.tensor([[1.01, 3.0], [1.0, 100.0]], dtype=torch.float64)).tolist() == [False, True]
    with pytest.raises(ValueError, match="too small"):
        Grid((0.0,), (1.0,), (2,), periodic_dims=(0,))
