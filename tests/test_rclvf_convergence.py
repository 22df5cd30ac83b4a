"""The R-CLVF's convergence region (``SolverSettings.rclvf_convergence``): the band of levels a RAS run reads, its
node region against a slow obvious dilation, agreement with the fully converged value there, the report of the
untested nodes, and the region's part in the value file's fingerprint."""

from __future__ import annotations

import dataclasses
import itertools

import pytest
import torch

from neural_ras.grid.rclvf import READ_CELLS, ReadRegion, dilate, read_band, solve_rclvf
from neural_ras.grid.settings import SolverSettings
from neural_ras.ground_truth import load_grid_values, read_region, solve_value, value_fingerprint
from neural_ras.problem import load_problem
from neural_ras.propagation import compute_im_level
from neural_ras.runtime import Runtime
from neural_ras.sets import Ball

EAGER = Runtime(threads=1, compile=False)


def _slow_dilate(mask: torch.Tensor, cells: int, periodic_dims: tuple[int, ...]) -> torch.Tensor:
    """Every node with a ``mask`` node at most ``cells`` index steps away along each dim (wrapped on periodic dims)."""
    shape = mask.shape
    out = torch.zeros_like(mask)
    for node in itertools.product(*(range(s) for s in shape)):
        for offset in itertools.product(range(-cells, cells + 1), repeat=len(shape)):
            other = []
            for d, (i, k) in enumerate(zip(node, offset, strict=True)):
                j = i + k
                if d in periodic_dims:
                    j %= shape[d]
                elif not 0 <= j < shape[d]:
                    break
                other.append(j)
            else:
                if mask[tuple(other)]:
                    out[node] = True
                    break
    return out


def test_dilate_matches_the_slow_box_dilation_with_and_without_wrapping():
    torch.manual_seed(0)
    mask = torch.rand(9, 7, 6) > 0.93
    for cells, periodic in [(1, ()), (2, (2,)), (2, (0, 2)), (4, (1,))]:
        assert torch.equal(dilate(mask, cells, periodic), _slow_dilate(mask, cells, periodic)), (cells, periodic)


def test_read_band_spans_the_im_level_and_the_last_target():
    values = torch.tensor([-1.0, 0.25, 0.5, 0.75, 3.0, 100.0], dtype=torch.float64)
    frozen = values >= 100.0
    start = torch.tensor([False, True, True, False, False, False])
    binding = torch.tensor([False, False, False, True, True, True])
    assert read_band(values, frozen, ReadRegion(start, binding)) == (0.75, 0.75)  # the target is inside I_M
    start[3:5] = True
    assert read_band(values, frozen, ReadRegion(start, binding)) == (0.75, 3.0)
    no_binding = torch.zeros_like(binding)
    assert read_band(values, frozen, ReadRegion(start, no_binding)) == (3.0, 3.0)  # l*: the largest finite value
    assert read_band(values, torch.ones_like(frozen), ReadRegion(start, binding)) == (float("inf"), float("-inf"))


@pytest.fixture(scope="module")
def di1():
    """Problem 1 on 41^2: its R-CLVF with the read band, and fully converged on every node (tolerance 1e-7)."""
    problem = load_problem("paper_di1", {"shape": [41, 41]})
    read = solve_value(problem, "rclvf", SolverSettings(), runtime=EAGER)
    full = solve_value(problem, "rclvf", SolverSettings(rclvf_convergence="grid", convergence_tol=1e-7,
                                                        max_horizon=40.0), runtime=EAGER)
    return problem, read, full


def test_the_read_value_agrees_with_the_fully_converged_one_on_its_region(di1):
    problem, read, full = di1
    report, tol = read.meta["convergence"], SolverSettings().convergence_tol
    assert read.meta["converged"] and full.meta["converged"]
    assert read.meta["converged_at"] < full.meta["converged_at"]  # the untested nodes were still moving
    values = read.values[0]
    frozen = values >= read.meta["divergence_cap"]
    lower, upper = report["band"]
    region = dilate((values >= lower) & (values <= upper) & ~frozen, READ_CELLS, problem.grid.periodic_dims) & ~frozen
    assert int(region.sum()) == report["nodes"] > 0
    error = (values - full.values[0]).abs()
    assert float(error[region].max()) < 10 * tol  # measured 1.9e-6
    assert float(error[~frozen].max()) > 100 * float(error[region].max())  # outside it was not (measured 1.1e-3)
    assert compute_im_level(problem, read) == pytest.approx(compute_im_level(problem, full), abs=10 * tol)
    assert torch.equal(frozen, full.values[0] >= full.meta["divergence_cap"])


def test_the_meta_reports_the_untested_nodes_and_the_history(di1):
    problem, read, full = di1
    report, tol = read.meta["convergence"], SolverSettings().convergence_tol
    assert report["rule"] == "read" and report["cells"] == READ_CELLS
    assert report["nodes"] + report["outside_nodes"] + read.meta["outside_count"] == problem.grid.num_nodes
    assert report["outside_nodes"] > 0 and report["outside_rate"] > tol  # moving when the run stopped
    taus, rates = zip(*report["history"], strict=True)
    assert taus[-1] == pytest.approx(read.meta["converged_at"]) and rates[-1] < tol <= min(rates[:-1])
    assert report["grid_rate"] == pytest.approx(max(report["outside_rate"], rates[-1]))
    assert full.meta["convergence"]["rule"] == "grid" and full.meta["convergence"]["history"][-1][1] < 1e-7


def test_a_value_file_solved_with_another_region_rule_is_refused(tmp_path):
    problem = dataclasses.replace(load_problem("paper_di1", {"shape": [21, 21]}), rclvf_offset=0.3)
    grid_rule = SolverSettings(accuracy="low", rclvf_convergence="grid")
    vf = solve_value(problem, "rclvf", grid_rule, runtime=EAGER)
    vf.save(tmp_path / "rclvf.npz")
    assert load_grid_values(problem, tmp_path, ["rclvf"], grid_rule, runtime=EAGER)["rclvf"].meta["convergence"]
    with pytest.raises(ValueError, match=r"solver\.rclvf_convergence\.rule: file 'grid', expected 'read'"):
        load_grid_values(problem, tmp_path, ["rclvf"], dataclasses.replace(grid_rule, rclvf_convergence="read"))


def test_the_read_fingerprint_holds_the_sets_the_region_comes_from():
    problem = load_problem("paper_di1", {"shape": [21, 21]})
    moved = dataclasses.replace(problem, targets=(Ball((0.1, 0.0), 0.5),))
    read, grid_rule = SolverSettings(), SolverSettings(rclvf_convergence="grid")
    assert value_fingerprint(problem, "rclvf", read) != value_fingerprint(moved, "rclvf", read)
    assert value_fingerprint(problem, "rclvf", grid_rule) == value_fingerprint(moved, "rclvf", grid_rule)
    assert value_fingerprint(problem, "rclvf", read)["solver"]["rclvf_convergence"]["last_target"] == repr(
        problem.targets[-1])


def test_read_region_masks_the_last_target_the_obstacle_and_the_edge():
    problem = load_problem("paper_di1", {"shape": [21, 21]})
    states = problem.grid.states(torch.float64)
    region = read_region(problem, states)
    r = problem.targets[-1].target_function(states)
    assert bool(region.start[r <= 0].all()) and not bool(region.start[r > 0.5].any())  # one cell is 0.2 per dim
    c = problem.forever_obstacle.obstacle_function(states)
    assert bool(region.binding[c >= 0].all()) and bool(region.binding[0].all() and region.binding[:, -1].all())
    assert not bool(region.binding[(c < 0)][1:-1].all())


def test_a_region_of_another_shape_and_an_unknown_rule_are_refused():
    problem = load_problem("paper_di1", {"shape": [21, 21]})
    states = problem.grid.states(torch.float64)
    bad = ReadRegion(torch.zeros(3, 3, dtype=torch.bool), torch.zeros(3, 3, dtype=torch.bool))
    with pytest.raises(ValueError, match=r"ReadRegion\.start must be a bool node mask of the grid shape"):
        solve_rclvf(problem.dynamics, problem.grid, problem.poi_distance(states), gamma=0.2, frame_dt=0.1,
                    settings=SolverSettings(accuracy="low"), offset=0.3, region=bad, runtime=EAGER)
    with pytest.raises(ValueError, match="unknown rclvf_convergence 'everywhere'"):
        SolverSettings(rclvf_convergence="everywhere")
