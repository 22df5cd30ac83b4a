"""Bad input and mismatched files in the library: every number of a problem finite and typed, plain problem
names, strict value-file metadata, unreadable files named, value times checked, values refused when solved
from other inputs (their fingerprint), non-converged values flagged, vacuous comparisons refused."""

from __future__ import annotations

import dataclasses
import json
import math
import re
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from neural_ras.configs import config_dir
from neural_ras.domain import Grid
from neural_ras.grid.settings import SolverSettings
from neural_ras.grid.value_function import GridValueFunction
from neural_ras.ground_truth import load_grid_values, solve_value
from neural_ras.neural.module import ValueFunctionModule
from neural_ras.problem import Problem
from neural_ras.propagation import PropagationSettings, propagate
from neural_ras.propagation.modes import PaperMode

LOW = SolverSettings(accuracy="low")


def _cart_cfg(**changes) -> dict:
    cfg = yaml.safe_load((config_dir() / "problem" / "cart1d.yaml").read_text())
    cfg["grid"]["shape"] = [41]
    cfg["rclvf_offset"] = 0.0  # p = 0 is stabilizable (and the offset pass is slow on a coarse grid)
    for dotted, value in changes.items():
        node = cfg
        *parents, last = dotted.split(".")
        for key in parents:
            node = node[int(key)] if isinstance(node, list) else node[key]
        node[int(last) if isinstance(node, list) else last] = value
    return cfg


@pytest.mark.parametrize(
    ("key", "value"),
    [
        ("dynamics.params.control_bound", math.nan),
        ("targets.0.radius", math.inf),
        ("targets.0.center", [math.nan]),
        ("grid.hi", [math.nan]),
        ("gamma", math.inf),
        ("hat_gamma", math.nan),
        ("poi", [math.nan]),
        ("reach_times", [0.0, math.inf]),
        ("named_states.inner.state", [math.nan]),
    ],
)
def test_every_number_of_a_problem_must_be_finite(key: str, value) -> None:
    with pytest.raises(ValueError, match=re.escape(f"problem.{key}") + ".* must be a finite number"):
        Problem.from_config(_cart_cfg(**{key: value}))


def test_non_finite_numbers_are_refused_by_the_constructors_too() -> None:
    from neural_ras.dynamics import make_dynamics
    from neural_ras.sets import Ball

    with pytest.raises(ValueError, match="finite"):
        make_dynamics("double_integrator", disturbance_bound=math.nan)  # used to mean "no disturbance"
    with pytest.raises(ValueError, match="finite"):
        make_dynamics("cart1d", control_bound=math.inf)
    with pytest.raises(ValueError, match="radius must be a finite number"):
        Ball([0.0], math.inf)
    problem = Problem.from_config(_cart_cfg())
    with pytest.raises(ValueError, match=r"problem\.gamma must be a finite number > 0, got nan"):
        dataclasses.replace(problem, gamma=math.nan)


@pytest.mark.parametrize(
    ("key", "value", "message"),
    [
        ("grid.shape", 41, r"grid\.shape must be a list of integers >= 2, got 41"),
        ("grid.shape", ["a", "b"], r"grid\.shape must be a list of integers >= 2, got \['a', 'b'\]"),
        ("grid.shape", [41.7], r"grid\.shape must be a list of integers >= 2, got \[41\.7\]"),
        ("grid.lo", ["x"], r"grid\.lo must be a list of finite numbers"),
        ("gamma", "abc", r"problem\.gamma must be a finite number > 0, got 'abc'"),
        ("frame_dt", "0.01", r"problem\.frame_dt must be a finite number > 0"),
        ("poi", 0.0, r"problem\.poi must be a list of finite numbers, got 0\.0"),
        ("targets", {"type": "ball"}, r"problem\.targets must be a list of set specs"),
        ("candidates", {"lo": [-1.0], "hi": [1.0], "shape": [5.5]}, r"problem\.candidates\.shape must be a list"),
    ],
)
def test_config_values_of_the_wrong_type_name_their_key(key: str, value, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        Problem.from_config(_cart_cfg(**{key: value}))


def test_grid_overrides_are_typed_too() -> None:
    with pytest.raises(ValueError, match=r"grid\.shape must be a list of integers >= 2, got \[41\.7\]"):
        Problem.from_config(_cart_cfg(), {"shape": [41.7]})
    with pytest.raises(ValueError, match="grid shape must be a list of integers"):
        Grid((0.0,), (1.0,), (4.5,))  # a float shape was silently truncated


@pytest.mark.parametrize("name", ["../../escape", "a/b", "..", ".", "", "with space", "x\\y"])
def test_problem_names_must_be_plain_file_names(name: str) -> None:
    with pytest.raises(ValueError, match=r"problem\.name must be a plain file name"):
        Problem.from_config(_cart_cfg(name=name))


def test_value_file_meta_is_strict_json(tmp_path: Path) -> None:
    grid = Grid((0.0,), (1.0,), (5,))
    vf = GridValueFunction(grid, torch.zeros(1, 5), torch.zeros(1), "rclvf",
                           {"a": math.nan, "divergence_cap": math.inf, "nested": [1.0, -math.inf]})
    path = vf.save(tmp_path / "rclvf.npz")
    with np.load(path) as data:
        text = str(data["meta"])

    def refuse(constant: str) -> None:
        raise ValueError(f"non-strict JSON constant {constant}")

    meta = json.loads(text, parse_constant=refuse)
    assert meta == {"a": None, "divergence_cap": None, "nested": [1.0, None]}


@pytest.mark.parametrize("content", ["truncated", "empty", "random", "npy"])
def test_unreadable_value_files_are_value_errors_naming_the_file(tmp_path: Path, content: str) -> None:
    good = solve_value(Problem.from_config(_cart_cfg()), "reach_1", LOW).save(tmp_path / "good.npz")
    bad = tmp_path / f"{content}.npz"
    if content == "npy":
        with bad.open("wb") as fh:
            np.save(fh, np.zeros(3))
    else:
        data = {"truncated": good.read_bytes()[:300], "empty": b"", "random": np.random.default_rng(0).bytes(4096)}
        bad.write_bytes(data[content])
    with pytest.raises(ValueError, match=re.escape(f"{bad} is not a readable value file") + ".*expected an npz"):
        GridValueFunction.load(bad)


def test_value_times_outside_the_values_domain_are_errors() -> None:
    grid = Grid((0.0,), (1.0,), (5,))
    states = torch.tensor([[0.3]], dtype=torch.float64)
    frames = torch.stack([torch.full((5,), v) for v in (1.0, 2.0, 3.0)])
    reach = GridValueFunction(grid, frames, torch.tensor([-1.0, -0.5, 0.0]), "reach")
    for t in (0.1, math.nan, -1.5):
        for query in (reach.value, reach.gradients, reach.evaluate):
            with pytest.raises(ValueError, match="outside"):
                query(states, t)
        with pytest.raises(ValueError, match="outside"):
            reach.frame(t)
    assert float(reach.value(states, 1e-12)) == 3.0 and float(reach.value(states, -1.0 - 1e-12)) == 1.0  # round-off
    stationary = GridValueFunction(grid, frames[:1], torch.zeros(1), "rclvf")
    assert float(stationary.value(states, -1e6)) == 1.0
    for t in (0.5, math.nan):
        with pytest.raises(ValueError, match="outside"):
            stationary.evaluate(states, t)
    module = ValueFunctionModule(problem=_cart_cfg(), value="rclvf", model={"width": 8, "depth": 1},
                                 sampler={"batch_size": 8}, value_settings={"horizon": 1.0})
    neural = module.value_function()
    for t in (0.5, math.nan):
        with pytest.raises(ValueError, match="outside"):
            neural.evaluate(states, t)
    assert neural.value(states, -50.0).shape == (1,)


@pytest.fixture()
def cart_values(tmp_path: Path) -> tuple[Problem, Path]:
    problem = Problem.from_config(_cart_cfg())
    grid_dir = tmp_path / "grid"
    load_grid_values(problem, grid_dir, PaperMode(problem).value_names(), LOW)  # solves and saves every value
    return problem, grid_dir


def test_values_solved_from_other_inputs_are_refused(cart_values, tmp_path: Path) -> None:
    problem, grid_dir = cart_values
    names = PaperMode(problem).value_names()
    assert sorted(load_grid_values(problem, grid_dir, names, LOW)) == ["rclvf", "reach_1"]
    cases = [
        (dataclasses.replace(problem, gamma=0.7), LOW, r"rclvf\.npz .*gamma: file 0\.5, expected 0\.7"),
        (Problem.from_config(_cart_cfg(**{"targets.0.radius": 0.4})), LOW, r"reach_1\.npz .*target: file 'Ball"),
        (Problem.from_config(_cart_cfg(**{"dynamics.params.control_bound": 2.0})), LOW, r"dynamics\.system\.params"),
        (Problem.from_config(_cart_cfg(name="cart1d_b")), LOW, r"problem: file 'cart1d', expected 'cart1d_b'"),
        (problem, SolverSettings(accuracy="high"), r"solver\.scheme: file 'upwind1', expected 'weno3'"),
        (problem, dataclasses.replace(LOW, max_horizon=50.0), r"rclvf\.npz .*solver\.max_horizon: file 100\.0"),
    ]
    for other, solver, message in cases:
        with pytest.raises(ValueError, match=message) as err:
            load_grid_values(other, grid_dir, PaperMode(other).value_names(), solver)
        assert f"neural-ras-grid problem={other.name} values=[" in str(err.value)
    # a value copied over another one of the same kind (reach_2 of another problem as reach_1) is refused
    other = Problem.from_config(_cart_cfg(name="cart1d_b", **{"reach_times": [0.0, 2.0]}))
    solve_value(other, "reach_1", LOW).save(grid_dir / "reach_1.npz")
    with pytest.raises(ValueError, match=r"reach_1\.npz .*problem: file 'cart1d_b'.*horizon: file 2\.0, expected 1\.0"):
        load_grid_values(problem, grid_dir, PaperMode(problem).value_names(), LOW)


def test_value_files_without_a_fingerprint_are_refused(cart_values) -> None:
    problem, grid_dir = cart_values
    old = GridValueFunction.load(grid_dir / "reach_1.npz")
    meta = {k: v for k, v in old.meta.items() if k != "fingerprint"}
    GridValueFunction(old.grid, old.values, old.times, old.kind, meta).save(grid_dir / "reach_1.npz")
    with pytest.raises(ValueError, match=r"reach_1\.npz has no fingerprint .*neural-ras-grid problem=cart1d values="
                                         r"\[reach_1\]"):
        load_grid_values(problem, grid_dir, PaperMode(problem).value_names(), LOW)


def test_fingerprint_is_json_ready_and_extensible() -> None:
    from neural_ras.ground_truth import value_fingerprint

    problem = Problem.from_config(_cart_cfg())
    print_ = value_fingerprint(problem, "rclvf", LOW)
    assert json.loads(json.dumps(print_, allow_nan=False)) == print_
    assert {"problem", "value", "poi", "gamma", "offset", "dynamics", "frame_dt", "grid", "solver"} <= set(print_)
    assert "solver" not in value_fingerprint(problem, "rclvf", None)
    assert value_fingerprint(problem, "reach_1", LOW)["horizon"] == 1.0


def test_missing_values_are_not_solved_into_an_unwritable_folder(tmp_path: Path, monkeypatch) -> None:
    import neural_ras.ground_truth as ground_truth

    def never(*args, **kwargs):
        raise AssertionError("a value was solved before the folder was checked")

    monkeypatch.setattr(ground_truth, "solve_value", never)
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    with pytest.raises(OSError, match=r"grid_dir .*a_file/grid is not a writable folder"):
        cart = Problem.from_config(_cart_cfg())
        load_grid_values(cart, blocker / "grid", PaperMode(cart).value_names(), LOW)


def test_non_converged_stationary_values_warn_once_where_they_are_used(cart_values) -> None:
    from neural_ras.value import UnconvergedValueWarning

    problem, grid_dir = cart_values
    values = load_grid_values(problem, grid_dir, PaperMode(problem).value_names(), LOW)
    values["rclvf"].meta["converged"] = False  # as a run that stopped at max_horizon records it
    states = problem.grid.states().reshape(-1, 1)[::4]
    settings = PropagationSettings(stabilize_budget=1.0)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("default")
        for _ in range(2):
            propagate(problem, values, states, settings=settings, im_level=0.5)
    unconverged = [w for w in caught if issubclass(w.category, UnconvergedValueWarning)]
    assert len(unconverged) == 1
    assert str(grid_dir / "rclvf.npz") in str(unconverged[0].message)
