"""``dubins4d`` end to end on a coarse grid: ``neural-ras-grid`` then ``neural-ras-ras`` (robust mode, the
falsification gate), a certified set that is neither empty nor every candidate, the 4-D figures, each accepted
state's closed loop (the controller rebuilt from the run's folder) meeting both deadlines clear of the obstacle
and ending in I_M, and a value file solved with other settings refused by its fingerprint (exit 2)."""

from __future__ import annotations

import json
import sys

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir

from neural_ras.configs import config_dir
from neural_ras.controller import ACSController
from neural_ras.grid.value_function import GridValueFunction
from neural_ras.workflows.grid import run_grid
from neural_ras.workflows.ras import run_ras

SHAPE = (21, 21, 9, 16)
COARSE = [
    "problem=dubins4d",
    f"grid.shape=[{','.join(map(str, SHAPE))}]",
    "solver.accuracy=high",
    "solver.dissipation=local",
    "solver.max_horizon=30",
    "runtime.compile=false",
    "progress=false",
]
"""The problem as shipped (targets, deadlines, obstacle, POI, offset) on a grid of 63504 nodes: 0.4 m in x and y,
9 headings, v still 0.2 m/s apart (the R-CLVF has no finite value on coarser speed axes or with first-order
upwind), the converged R-CLVF capped at 30 s. At this spacing global Lax-Friedrichs dissipation (its speed
bound is the v box's 2 m/s at every node) erodes the chained values: chain_2 at its start is negative on 17
(ENO2) or 359 (WENO3) of target 1's 3024 nodes, and no candidate is certified (with ENO2 not even with a 10 s
second window). Local dissipation (each node's own speed) keeps them: with WENO3 / TVD-RK3 290 of the 588
candidates below are accepted (with ENO2 259, but one of the 300 scenario runs fails). The chained margin stays
the default cell (a quarter cell lets scenario runs fail at this spacing). About 20 s for the values and 15 s
for the ras run on one core."""
RAS = ["candidates.lo=[-3.5,0.0,-3.141592653589793,0.0]", "candidates.hi=[-0.5,3.0,3.141592653589793,1.0]",
       "candidates.shape=[7,7,4,3]", "gate.scenario_runs=300"]
"""Candidates round target 1 at speeds 0, 0.5 and 1 m/s, 4 headings; 300 scenario runs instead of 14000 (the
full bound's runs would take minutes). At this coarse spacing a scenario run fails about once in a thousand
(one each of 1000 runs with gate seeds 1 and 2; none in 300 with the default seed 0, none in 580 closed-loop
rollouts with disturbance seeds 3 and 11), against none in 14000 on the shipped grid: the check catches a
certificate that fails one run in a hundred (300 runs all pass with probability 0.05), not one in a
thousand."""
pytestmark = pytest.mark.usefixtures("one_thread")


def _compose(tool: str, overrides: list[str]):
    with initialize_config_dir(version_base="1.3", config_dir=str(config_dir())):
        return compose(tool, overrides=overrides)


def _ras_args() -> list[str]:
    return [a for a in COARSE if a != "progress=false"] + RAS


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> dict:
    root = tmp_path_factory.mktemp("dubins4d")
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        paths = run_grid(_compose("grid", [*COARSE, f"output_dir={root / 'grid'}"]))
        report = run_ras(_compose("ras", [*_ras_args(), f"grid_dir={root / 'grid'}", f"output_dir={root / 'ras'}"]))
    finally:
        torch.set_num_threads(previous)
    return {"root": root, "paths": paths, "report": report}


def test_the_grid_tool_writes_robust_modes_values_and_4d_figures(run) -> None:
    assert sorted(run["paths"]) == ["chain_1", "chain_2", "finish", "rclvf"]
    for name, path in run["paths"].items():
        vf = GridValueFunction.load(path)
        assert tuple(vf.values.shape[1:]) == SHAPE
        fingerprint = vf.meta["fingerprint"]
        assert fingerprint["value"] == name
        assert fingerprint["dynamics"]["system"]["system"] == "dubins4d"
        assert fingerprint["solver"]["scheme"] == "weno3" and fingerprint["solver"]["dissipation"] == "local"
        assert path.with_suffix(".png").stat().st_size > 1000
    assert GridValueFunction.load(run["paths"]["chain_1"]).meta["fingerprint"]["chained_to"]


def test_robust_run_certifies_some_but_not_all_candidates(run) -> None:
    report, out = run["report"], run["root"] / "ras"
    assert report["mode"] == "robust"
    assert report["candidates"] == 7 * 7 * 4 * 3
    assert 0 < report["accepted"] < report["candidates"]
    assert report["gate"]["scenario"]["runs"] == 300
    assert report["gate"]["scenario"]["failures"] == 0
    assert sum(report["reasons"].values()) == report["candidates"]
    assert report["reasons"]["MISSED_TARGET"] + report["reasons"]["EMPTY_ACS"] > 0
    assert json.loads((out / "report.json").read_text())["accepted"] == report["accepted"]
    with np.load(out / "ras.npz") as ras:
        assert ras["states"].shape == (report["candidates"], 4) and int(ras["accepted"].sum()) == report["accepted"]
    assert (out / "ras.png").stat().st_size > 1000


def test_every_accepted_state_meets_both_deadlines_in_the_controllers_closed_loop(run) -> None:
    """The controller a user rebuilds from the run's folder, under a bang-bang disturbance per RK4 sub-step
    the run never drew: in target 1 at 4 s, in target 2 at 10 s, never in the obstacle, in I_M at 15 s."""
    out = run["root"] / "ras"
    with np.load(out / "ras.npz") as ras:
        states = torch.from_numpy(ras["states"][ras["accepted"]])
    controller = ACSController.from_ras_run(out)
    problem = controller.problem
    deadlines = problem.reach_times[1:]
    assert deadlines == (4.0, 10.0)
    end = deadlines[-1] + problem.finish_horizon
    rollout = controller.rollout(states, end, disturbance="bang_bang_substep", seed=3,
                                 keys=controller.keys_for(states))
    for target, deadline in zip(problem.targets, deadlines, strict=True):
        at = round(deadline / controller.delta)
        assert float(rollout.times[at]) == pytest.approx(deadline)
        assert bool((target.target_function(rollout.states[at]) <= 0).all()), deadline
    assert not bool(rollout.obstacle_hit.any())
    assert bool((problem.forever_obstacle.obstacle_function(rollout.states) < 0).all())
    assert bool(rollout.in_im[-1].all())


def test_a_value_solved_with_other_settings_is_refused_by_its_fingerprint(run, monkeypatch, capsys) -> None:
    """The ras tool on the grid folder with another solver accuracy: exit 2, one line naming the file and the
    differing field, and nothing solved again."""
    from neural_ras.cli.ras import main

    grid_dir = run["root"] / "grid"
    before = {p.name: p.stat().st_mtime_ns for p in grid_dir.glob("*.npz")}
    args = [a.replace("solver.accuracy=high", "solver.accuracy=medium") for a in _ras_args()]
    assert "solver.accuracy=medium" in args
    monkeypatch.setattr(sys, "argv", ["neural-ras-ras", *args, f"grid_dir={grid_dir}",
                                      f"output_dir={run['root'] / 'other'}", "plot=false"])
    with pytest.raises(SystemExit) as exc:
        main()
    assert exc.value.code == 2
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.startswith("neural-ras-ras: error: ")]
    assert len(lines) == 1, err[-2000:]
    assert "was solved from other inputs than dubins4d's" in lines[0] and "solver" in lines[0]
    assert {p.name: p.stat().st_mtime_ns for p in grid_dir.glob("*.npz")} == before
    assert not (run["root"] / "other" / "report.json").exists()
