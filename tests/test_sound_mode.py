"""Sound mode (``ras.mode=sound``): the proof against closed forms, brute force and an independent simulation.

``cart1d_disturbed`` (``x' = x + u + d``, ``|u| <= 1``, ``|d| <= 0.3``; see tests/test_robust_mode.py): with the
values solved for the full control box (no reserve) and without chain margins, the true RAS set is
``CHAIN_1 = tube(0.15, min(0.45, CHAIN_2 hi), 0.5 s)`` with ``CHAIN_2 = tube(-0.35, -0.05, 1 s)`` at
``c = u_max - d_max = 0.7``; the proven set must lie inside it and within two grid cells of it. The rebuilt
controller is driven by the cart's exact flow (no code shared with the proof) under bang-bang, corner and
sine disturbance signals from every proven state.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import os
import subprocess
import sys

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir

from neural_ras.certification.proof import ProofSettings, ProvenController, prove_run
from neural_ras.certification.proof.bounds import StepBounds, candidate_controls, held_move
from neural_ras.certification.proof.cells import CellGrid, overlapped
from neural_ras.certification.proof.invariance import NOT_PROVEN, ImProof, largest_level, prove_im
from neural_ras.certification.proof.run import proven_states
from neural_ras.certification.proof.step import hopeful
from neural_ras.certification.proof.sweep import cell_speed, proof_step, step_base
from neural_ras.configs import config_dir
from neural_ras.domain import Grid
from neural_ras.dynamics import Cart1D, DoubleIntegrator, Dubins3D, Dubins4D, SingleIntegrator
from neural_ras.dynamics.enclosure import interval_cos, velocity_enclosure
from neural_ras.grid.settings import SolverSettings
from neural_ras.ground_truth import solve_value
from neural_ras.problem import load_problem
from neural_ras.propagation import compute_im_level
from neural_ras.workflows.ras import run_ras

SHAPE = 101
H = 4.0 / (SHAPE - 1)
C = 0.7
PROOF = ProofSettings(refine=2, held_cells=4.0)


def tube(a: float, b: float, tau: float, c: float = C) -> tuple[float, float]:
    """The closed-form robust reach tube of ``[a, b]`` over ``tau`` seconds."""
    return (a + c) * math.exp(-tau) - c, (b - c) * math.exp(-tau) + c


CHAIN_2 = tube(-0.35, -0.05, 1.0)
RAS = tube(0.15, min(0.45, CHAIN_2[1]), 0.5)
STATES = torch.linspace(-1.0, 1.0, 2001, dtype=torch.float64).unsqueeze(-1)


@pytest.fixture(scope="module")
def cart():
    problem = load_problem("cart1d_disturbed", {"shape": [SHAPE]})
    settings = SolverSettings(control_reserve=0.0, chain_margin_cells=0.0)
    values = {}
    with torch.inference_mode(False):
        for name in ("rclvf", "finish", "chain_2", "chain_1"):
            values[name] = solve_value(problem, name, settings, dependencies=values)
    return problem, values, prove_run(problem, values, STATES, PROOF)


def _interval(proven: torch.Tensor) -> tuple[float, float]:
    inside = STATES[proven, 0]
    assert inside.numel() > 0
    assert inside.numel() == int(((STATES[:, 0] >= inside.min()) & (STATES[:, 0] <= inside.max())).sum())
    return float(inside.min()), float(inside.max())


def test_the_cart_proven_set_lies_inside_the_closed_form_and_within_two_cells(cart):
    _, _, run = cart
    lo, hi = _interval(run.proven)
    assert RAS[0] <= lo <= RAS[0] + 2 * H, (lo, RAS)
    assert RAS[1] - 2 * H <= hi <= RAS[1], (hi, RAS)
    assert run.certificate()["kind"] == "proof"
    assert run.proof.im.level is not None and run.proof.im.level <= run.proof.im.l_star


def test_a_state_is_proven_only_in_a_cell_the_table_controls(cart):
    """A cell whose level lies below its least corner holds no state of ``C_0``: a state there is not proven
    even where the interpolant's rounding puts it at its cell's level (here forged to its value exactly), and
    every proven state's cell has a control at step 0."""
    problem, _, run = cart
    proof = run.proof
    cells = CellGrid(problem.grid.refined(proof.settings.refine))
    table = proof.tables[0].reshape(-1)
    assert bool((table[cells.cell_of(STATES[run.proven])] != NOT_PROVEN).all())
    empty = int((table == NOT_PROVEN).nonzero()[0, 0])
    lo, hi = cells.boxes((0,))
    x = (0.5 * (lo + hi)).reshape(-1, 1)[empty:empty + 1]
    forged = proof.start_levels.clone().reshape(-1)
    forged[empty] = cells.grid.interpolate(proof.start_nodes, x)[0]
    forged_proof = dataclasses.replace(proof, start_levels=forged.reshape(proof.start_levels.shape))
    assert not bool(proven_states(problem, forged_proof, x).any())


def test_a_wider_disturbance_box_makes_the_proof_refuse_states_it_accepted(cart):
    problem, values, run = cart
    wider = dataclasses.replace(problem, dynamics=Cart1D(control_bound=1.0, disturbance_bound=0.35))
    mutated = prove_run(wider, values, STATES, PROOF)
    assert bool((mutated.proven <= run.proven).all())
    assert int(mutated.proven.sum()) < int(run.proven.sum())


class _NoDisturbanceTerm(Cart1D):
    """The cart with its disturbance term ``G_d d`` dropped from the dynamics the proof encloses (a bug the
    closed-form test must catch)."""

    def disturbance_matrix(self, states):
        return torch.zeros(*states.shape, self.disturbance_dim, dtype=states.dtype)


def test_a_dropped_dynamics_term_is_caught_by_the_closed_form(cart):
    problem, values, _ = cart
    mutant = dataclasses.replace(problem, dynamics=_NoDisturbanceTerm(control_bound=1.0, disturbance_bound=0.3))
    lo, hi = _interval(prove_run(mutant, values, STATES, PROOF).proven)
    assert lo < RAS[0] or hi > RAS[1], "the mutation went unnoticed"


def _cart_flow(x: np.ndarray, u: np.ndarray, d: np.ndarray, tau: float) -> np.ndarray:
    """The cart's exact flow with ``u`` and ``d`` held for ``tau``: ``(x + u + d) e^tau - (u + d)``."""
    return (x + u + d) * math.exp(tau) - (u + d)


def _signals(count: int, seed: int):
    """Disturbance signals ``(name, d(t) (count,))`` within ``|d| <= 0.3``."""
    rng = np.random.default_rng(seed)
    signs = rng.choice([-1.0, 1.0], size=(count, 4096))
    phases, rates = rng.uniform(0, 2 * np.pi, count), rng.uniform(1.0, 20.0, count)
    yield "corner +", lambda t, i: 0.3 * np.ones(count)
    yield "corner -", lambda t, i: -0.3 * np.ones(count)
    yield "bang-bang", lambda t, i: 0.3 * signs[:, i % 4096]
    yield "sine", lambda t, i: 0.3 * np.sin(rates * t + phases)


def _sound_cfg(tmp_path, *overrides):
    with initialize_config_dir(version_base="1.3", config_dir=str(config_dir())):
        return compose(config_name="ras", overrides=[
            "problem=cart1d_disturbed", f"grid.shape=[{SHAPE}]", "ras.mode=sound", "proof.refine=4",
            "proof.held_cells=4", "proof.im_refine=8", "candidates.shape=[81]", f"grid_dir={tmp_path}/grid",
            f"output_dir={tmp_path}/ras", "plot=false", "runtime.threads=1", *overrides])


def test_the_rebuilt_controller_never_fails_from_a_proven_state_under_independent_signals(tmp_path):
    report = run_ras(_sound_cfg(tmp_path))
    assert report["certificate"]["kind"] == "proof" and report["accepted"] > 0
    controller = ProvenController.from_ras_run(tmp_path / "ras")
    # a held step moves up to 4 grid cells, I_M's cells are 8 times as fine: its controls move half a cell
    assert controller.substeps == 8
    problem = controller.problem
    data = np.load(tmp_path / "ras" / "ras.npz")
    x0 = data["states"][data["accepted"]][:, 0]
    delta, pieces = controller.im_delta, 4
    deadlines = {round(t / delta): target for t, target in zip(problem.reach_times[1:], problem.targets)}
    for name, signal in _signals(x0.size, seed=0):
        x, loop = x0.copy(), controller.start(torch.from_numpy(x0).unsqueeze(-1))
        for k in range(round((problem.reach_times[-1] + problem.finish_horizon + 2.0) / delta)):
            if k in deadlines:
                miss = deadlines[k].target_function(torch.from_numpy(x).unsqueeze(-1)) > 0
                assert not bool(miss.any()), f"{name}: missed the target at {k * delta} s from {x0[miss.numpy()][:3]}"
            u = loop.control(torch.from_numpy(x).unsqueeze(-1))[:, 0].numpy()
            for j in range(pieces):
                x = _cart_flow(x, u, signal((k + j / pieces) * delta, k * pieces + j), delta / pieces)
        assert bool(loop.handed.all()) and bool(controller.in_im(torch.from_numpy(x).unsqueeze(-1)).all()), name
    # a state in a cell I_M's table does not control is not in I_M, even at the level (forged to its value)
    empty = int((controller.im_table.reshape(-1) == NOT_PROVEN).nonzero()[0, 0])
    lo, hi = controller.im_cells.boxes((0,))
    centre = (0.5 * (lo + hi)).reshape(-1, 1)[empty:empty + 1]
    controller.im_levels[empty] = float(controller.im_cells.grid.interpolate(controller._im_nodes, centre)[0])
    assert not bool(controller.in_im(centre).any())


def test_a_proof_that_proves_nothing_exits_1_with_the_reason(tmp_path):
    env = {**os.environ, "MPLBACKEND": "Agg", "OMP_NUM_THREADS": "1"}
    env.pop("HYDRA_FULL_ERROR", None)
    res = subprocess.run([sys.executable, "-m", "neural_ras.cli.ras", "problem=cart1d_disturbed", "grid.shape=[21]",
                          "ras.mode=sound", "plot=false", "runtime.threads=1", f"grid_dir={tmp_path}/grid",
                          f"output_dir={tmp_path}/ras"], capture_output=True, text=True, timeout=300, env=env)
    assert res.returncode == 1, res.stderr[-2000:]
    assert "the proof certifies none of 21 candidates" in res.stderr
    assert "the certificate is empty at s = 0" in res.stderr
    assert (tmp_path / "ras" / "report.json").is_file()


def test_sound_mode_refuses_networks_and_too_many_controls(tmp_path):
    with pytest.raises(ValueError, match="proves grid values"):
        run_ras(_sound_cfg(tmp_path, "source=neural", f"runs={tmp_path}/runs"))
    with pytest.raises(ValueError, match=r"proof.control_levels=16 gives 256"):
        run_ras(_sound_cfg(tmp_path, "problem=dubins4d", "grid.shape=[9,9,8,5]", "candidates.shape=[3,3,3,3]",
                           "proof.control_levels=16"))


SYSTEMS = [Cart1D(1.0, 0.3), DoubleIntegrator(1.0, 0.2), Dubins3D(1.0, math.pi, 0.2), SingleIntegrator(2, 1.0),
           Dubins4D()]


@pytest.mark.parametrize("dynamics", SYSTEMS, ids=lambda d: type(d).__name__)
def test_velocity_enclosures_hold_every_sampled_velocity(dynamics):
    gen = torch.Generator().manual_seed(1)
    n, m, k = dynamics.state_dim, dynamics.control_dim, dynamics.disturbance_dim
    lo = torch.rand(50, n, generator=gen, dtype=torch.float64) * 6 - 3
    hi = lo + torch.rand(50, n, generator=gen, dtype=torch.float64) * 2
    ulo, uhi = dynamics.box("control", lo)
    for u in candidate_controls(dynamics, 3):
        vlo, vhi = velocity_enclosure(dynamics, lo, hi, u)
        w = torch.rand(50, 400, n, generator=gen, dtype=torch.float64)
        x = lo.unsqueeze(1) + w * (hi - lo).unsqueeze(1)
        d = None
        if k:
            dlo, dhi = dynamics.box("disturbance", lo)
            d = dlo + torch.randint(0, 2, (50, 400, k), generator=gen).to(torch.float64) * (dhi - dlo)
        v = dynamics.dynamics(x, u.expand(50, 400, m), d)
        assert bool((v >= vlo.unsqueeze(1)).all() and (v <= vhi.unsqueeze(1)).all())
    assert bool((ulo <= uhi).all())


@pytest.mark.parametrize("dynamics", SYSTEMS, ids=lambda d: type(d).__name__)
def test_held_move_holds_every_sampled_path_and_tightens_with_substeps(dynamics):
    """Over a held step, every sampled state of a box, driven by a fine RK4 path under a disturbance switching
    between random corners, stays in the box's sweep and ends within its displacement box
    (:func:`held_move`), with one sub-step and with eight; eight give boxes inside one's, and narrower
    displacement boxes under some control wherever the drift depends on the state."""
    gen = torch.Generator().manual_seed(2)
    n, m, k = dynamics.state_dim, dynamics.control_dim, dynamics.disturbance_dim
    lo = torch.rand(40, n, generator=gen, dtype=torch.float64) * 4 - 2
    hi = lo + torch.rand(40, n, generator=gen, dtype=torch.float64) * 0.3
    reach, delta, paths = 1.0, 0.1, 64
    narrower = False
    for u in candidate_controls(dynamics, 3):
        window = velocity_enclosure(dynamics, lo - reach, hi + reach, u)
        assert bool(((delta * window[0]).abs() <= reach).all() and ((delta * window[1]).abs() <= reach).all())
        boxes = {steps: held_move(dynamics, lo, hi, u, delta, window, steps) for steps in (1, 8)}
        x0 = lo.unsqueeze(1) + torch.rand(40, 50, n, generator=gen, dtype=torch.float64) * (hi - lo).unsqueeze(1)
        x, low, high = x0.reshape(-1, n), x0.reshape(-1, n), x0.reshape(-1, n)
        for _ in range(paths):
            d = None
            if k:
                dlo, dhi = dynamics.box("disturbance", x)
                d = dlo + torch.randint(0, 2, (x.shape[0], k), generator=gen).to(torch.float64) * (dhi - dlo)
            x = dynamics.rk4_step(x, u.expand(x.shape[0], m), d, delta / paths)
            low, high = torch.minimum(low, x), torch.maximum(high, x)
        moved = (x - x0.reshape(-1, n)).reshape(40, 50, n)
        for move_lo, move_hi, sweep_lo, sweep_hi in boxes.values():
            assert bool((moved >= move_lo.unsqueeze(1) - 1e-9).all() and (moved <= move_hi.unsqueeze(1) + 1e-9).all())
            assert bool((low.reshape(40, 50, n) >= sweep_lo.unsqueeze(1) - 1e-9).all())
            assert bool((high.reshape(40, 50, n) <= sweep_hi.unsqueeze(1) + 1e-9).all())
        one, eight = boxes[1], boxes[8]
        assert all(bool((b >= a - 1e-12).all()) for a, b in zip(one[::2], eight[::2]))  # lower ends rise
        assert all(bool((b <= a + 1e-12).all()) for a, b in zip(one[1::2], eight[1::2]))  # upper ends fall
        narrower |= bool(((one[1] - one[0]) - (eight[1] - eight[0]) > 1e-6).any())
    assert narrower == (not isinstance(dynamics, SingleIntegrator))  # its drift is constant


@pytest.mark.parametrize("source,target", [(1, 2), (2, 1), (3, 2), (4, 4)])
def test_overlapped_reduces_over_the_cells_each_target_cell_meets_and_node_levels_over_those_around(source, target):
    """:func:`overlapped` against a brute-force test of which cells' boxes meet (a periodic dim included), and
    :meth:`ImProof.node_levels` against the least level of the cells that hold each node."""
    grid = Grid((0.0, -math.pi), (2.0, math.pi), (5, 6), periodic_dims=(1,))
    fine, coarse = CellGrid(grid.refined(source)), CellGrid(grid.refined(target))
    gen = torch.Generator().manual_seed(13)
    values = torch.rand(fine.shape, generator=gen, dtype=torch.float64)
    out = overlapped(values, fine, coarse, torch.amin)
    flo, fhi = (b.reshape(-1, 2) for b in fine.boxes((0, 0)))
    clo, chi = (b.reshape(-1, 2) for b in coarse.boxes((0, 0)))
    meets = ((flo.unsqueeze(0) < chi.unsqueeze(1) - 1e-12) & (fhi.unsqueeze(0) > clo.unsqueeze(1) + 1e-12)).all(-1)
    brute = torch.where(meets, values.reshape(1, -1), torch.full_like(meets, torch.inf, dtype=torch.float64))
    assert torch.equal(out.reshape(-1), brute.min(-1).values)
    im = ImProof(values, 1.0, 1.0, 0.1, 1, True, torch.zeros(fine.shape, dtype=torch.uint8),
                 torch.zeros(fine.shape, dtype=torch.bool))
    nodes = grid.states(dtype=torch.float64).reshape(-1, 2)
    centre = 0.5 * (flo + fhi)
    half = 0.5 * torch.tensor(fine.spacings, dtype=torch.float64)
    gap = (nodes.unsqueeze(1) - centre.unsqueeze(0)).abs()
    gap[..., 1] = torch.minimum(gap[..., 1], 2 * math.pi - gap[..., 1])  # the periodic heading wraps
    holds = (gap <= half + 1e-12).all(-1)
    around = torch.where(holds, values.reshape(1, -1), torch.full_like(holds, torch.inf, dtype=torch.float64))
    assert torch.equal(im.node_levels(fine, grid).reshape(-1), around.min(-1).values)


def test_interval_cos_is_the_range_of_cos_on_each_interval():
    lo = torch.linspace(-10, 10, 301, dtype=torch.float64)
    hi = lo + torch.linspace(0, 7, 301, dtype=torch.float64)
    clo, chi = interval_cos(lo, hi)
    dense = torch.cos(lo.unsqueeze(-1) + torch.linspace(0, 1, 20001, dtype=torch.float64) * (hi - lo).unsqueeze(-1))
    assert torch.allclose(clo, dense.min(-1).values, atol=1e-7) and torch.allclose(chi, dense.max(-1).values, atol=1e-7)
    assert bool((clo <= dense.min(-1).values).all() and (chi >= dense.max(-1).values).all())


def test_the_invariant_level_avoids_every_forbidden_interval():
    gen = torch.Generator().manual_seed(3)
    for _ in range(20):
        starts = torch.rand(15, generator=gen, dtype=torch.float64)
        ends = starts + torch.rand(15, generator=gen, dtype=torch.float64) * 0.2
        unsafe = torch.rand(2, generator=gen, dtype=torch.float64) + 0.5
        level = largest_level(1.2, unsafe, starts, ends)
        grid = torch.linspace(-0.5, 1.2, 20001, dtype=torch.float64)
        free = (grid < unsafe.min()) & ~((starts <= grid.unsqueeze(-1)) & (grid.unsqueeze(-1) < ends)).any(-1)
        assert level < unsafe.min() and not bool(((starts <= level) & (level < ends)).any())
        assert level >= float(grid[free].max()) - 1e-12


def test_i_m_is_kept_by_its_table_from_every_sampled_state_under_every_corner_disturbance():
    """``I_M``'s fixed point (a level per cell) on DI problem 3's R-CLVF at 61^2: from states sampled in it, each
    cell's control held for ``I_M``'s step under every corner disturbance (a fine RK4 path) ends in it again, in
    a cell it meets and at most that cell's level; its levels stay at most ``l*``, and a lower ``l*`` gives levels
    no higher (the greatest fixed point below a cap falls with the cap)."""
    problem = load_problem("paper_di3", {"shape": [61, 61]})
    with torch.inference_mode(False):
        rclvf = solve_value(problem, "rclvf", SolverSettings(), dependencies={})
    nodes = rclvf.frame(0.0).to(torch.float64)
    settings = ProofSettings()
    controls = candidate_controls(problem.dynamics, settings.control_levels)
    delta = proof_step(problem, controls, settings)
    cells = CellGrid(problem.grid)
    bounds = StepBounds.build(problem, cells, delta, controls, settings.split, settings.enclosure_steps)
    safe = bounds.valid & bounds.clear(problem.forever_obstacle)
    l_star = compute_im_level(problem, rclvf)

    def fixed_point(top: float):
        return prove_im(problem, bounds, nodes, safe, top, 1e-9, settings.multiplier_values(), settings.im_rounds)

    im, lower = fixed_point(l_star), fixed_point(0.5 * l_star)
    assert im.settled and im.level is not None and im.level <= l_star and im.rounds > 1
    assert bool((lower.levels <= im.levels).all()) and int(lower.meets().sum()) < int(im.meets().sum())
    meets, levels = im.meets().reshape(-1), im.levels.reshape(-1)
    gen = torch.Generator().manual_seed(12)
    lo, _ = cells.boxes((0,) * problem.grid.ndim)
    x = lo.reshape(-1, 2)[meets].repeat_interleave(40, 0)
    x = x + torch.rand(x.shape, generator=gen, dtype=torch.float64) * torch.tensor(cells.spacings)
    kept = problem.grid.interpolate(nodes, x) <= levels[cells.cell_of(x)]
    x = x[kept]
    assert x.shape[0] > 100
    u = controls[im.table.reshape(-1)[cells.cell_of(x)].long()]
    for d in (-0.2, 0.2):
        y = _rk4(problem.dynamics, x, u, torch.tensor([d], dtype=torch.float64), delta, steps=32)
        end = cells.cell_of(y)
        assert bool((end >= 0).all()) and bool(meets[end].all())
        assert bool((problem.grid.interpolate(nodes, y) <= levels[end] + 1e-9).all())


def _rk4(dynamics, x: torch.Tensor, u: torch.Tensor, d: torch.Tensor, seconds: float, steps: int = 64) -> torch.Tensor:
    """``x`` ``(N, n)`` moved ``seconds`` with ``u`` and ``d`` held, by ``steps`` RK4 steps."""
    controls, disturbances = u.expand(x.shape[0], -1), d.expand(x.shape[0], -1)
    for _ in range(steps):
        x = dynamics.rk4_step(x, controls, disturbances, seconds / steps)
    return x


def _small_problem(name: str):
    return load_problem(name, {"shape": [13, 13] if name == "paper_di3" else [9, 9, 8]})


def _random_fields(grid, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    gen = torch.Generator().manual_seed(seed)
    start = torch.rand(grid.shape, generator=gen, dtype=torch.float64)
    return start, start + 0.05 * torch.rand(grid.shape, generator=gen, dtype=torch.float64)


def _landing(problem, start: torch.Tensor, end: torch.Tensor, split: int = 1, steps: int = 1):
    """``(bounds, multipliers, M)``: the landing bound of every cell of ``problem``'s grid, three controls per
    dim, one-cell held steps, each cell's states in ``split`` parts along the dims the drift depends on, the
    displacement boxes over ``steps`` sub-steps."""
    controls = candidate_controls(problem.dynamics, 3)
    delta = proof_step(problem, controls, ProofSettings(held_cells=1.0, certificate="grid"))
    bounds = StepBounds.build(problem, CellGrid(problem.grid), delta, controls, split, steps)
    multipliers = ProofSettings().multiplier_values()
    flat = torch.arange(math.prod(bounds.cells.shape))
    return bounds, multipliers, bounds.landing_bound(start, end, flat, multipliers)


@pytest.mark.parametrize("name,split", [("paper_di3", 1), ("paper_dubins_pi", 1), ("paper_dubins_pi", 3)])
def test_the_landing_bound_holds_for_sampled_states_controls_disturbances_and_multipliers(name, split):
    """``M(lambda)`` bounds ``V'(y) - lambda V(x)`` for random node fields on a small grid, for states sampled in
    each cell, every candidate control, constant corner disturbances and every multiplier, the end ``y`` from a
    fine RK4 path (also with each cell's states bounded in parts)."""
    problem = _small_problem(name)
    grid, dynamics = problem.grid, problem.dynamics
    start, end = _random_fields(grid, 4)
    bounds, multipliers, bound = _landing(problem, start, end, split)
    controls, flat = bounds.controls, torch.arange(bound.shape[0])
    gen = torch.Generator().manual_seed(6)
    lo, _ = bounds.cells.boxes((0,) * grid.ndim)
    lo = lo.reshape(-1, grid.ndim)
    samples = 16
    offsets = torch.rand(lo.shape[0], samples, grid.ndim, generator=gen, dtype=torch.float64)
    x = lo.unsqueeze(1) + offsets * torch.tensor(grid.spacings, dtype=torch.float64)
    x = x.reshape(-1, grid.ndim)
    rows = flat.repeat_interleave(samples)
    dlo, dhi = dynamics.box("disturbance", x)
    corners = torch.cartesian_prod(*[torch.stack([a, b]) for a, b in zip(dlo, dhi)])
    corners = corners.reshape(-1, dynamics.disturbance_dim)
    before = grid.interpolate(start, x)
    for j, u in enumerate(controls):
        ok = torch.isfinite(bound[rows, j, 0])
        assert bool(ok.any())
        worst = torch.full((rows.numel(), multipliers.numel()), -torch.inf, dtype=torch.float64)
        for d in corners:
            after = grid.interpolate(end, grid.wrap(_rk4(dynamics, x, u, d, bounds.delta)))
            worst = torch.maximum(worst, after.unsqueeze(-1) - multipliers * before.unsqueeze(-1))
        assert bool((worst[ok] <= bound[rows, j][ok] + 1e-9).all()), float((worst - bound[rows, j])[ok].max())


@pytest.mark.parametrize("name", ["paper_di3", "paper_dubins_pi"])
def test_the_landing_bound_is_exact_for_affine_values(name):
    """For affine ``V = q . x + c`` and ``V' = p . x + c'`` every cell's polynomial is the same plane, so ``M(lambda)``
    is the exact greatest ``p . (x + D) - lambda q . x`` over the cell and the displacement box (no first-order
    slack, no state left out of a landing sub-box)."""
    problem = _small_problem(name)
    grid = problem.grid
    states = grid.states(dtype=torch.float64)
    p, q = torch.tensor([0.7, -1.3, 0.4][:grid.ndim], dtype=torch.float64), torch.tensor([-0.2, 0.9, 1.1][:grid.ndim],
                                                                                       dtype=torch.float64)
    if grid.periodic_dims:  # a plane cannot wrap: keep it flat along the periodic dim
        p[list(grid.periodic_dims)], q[list(grid.periodic_dims)] = 0.0, 0.0
    start, end = (states @ q + 0.3).reshape(grid.shape), (states @ p - 0.1).reshape(grid.shape)
    bounds, multipliers, bound = _landing(problem, start, end)
    lo, hi = bounds.cells.boxes((0,) * grid.ndim)
    lo, hi = lo.reshape(-1, 1, 1, grid.ndim), hi.reshape(-1, 1, 1, grid.ndim)
    slope = p - multipliers.view(1, 1, -1, 1) * q
    cell_part = torch.maximum(slope * lo, slope * hi).sum(-1)
    move = torch.maximum(p * bounds.move_lo, p * bounds.move_hi).sum(-1).unsqueeze(-1)
    exact = cell_part + move - 0.1 - multipliers * 0.3
    finite = torch.isfinite(bound)
    assert bool(finite.any())
    assert torch.allclose(bound[finite], exact[finite], atol=1e-9, rtol=0)


@pytest.mark.parametrize("name,points", [("paper_di3", 11), ("paper_dubins_pi", 5)])
def test_the_landing_bound_covers_every_state_and_displacement_of_the_box(name, points):
    """``M(lambda)`` is at least ``V'(x + D) - lambda V(x)`` for random node fields at a lattice of states of each
    cell (faces included) and every corner ``D`` of the cell's displacement box: the pairs the bound is exact on,
    whichever cell ``x + D`` lies in."""
    problem = _small_problem(name)
    grid = problem.grid
    start, end = _random_fields(grid, 5)
    bounds, multipliers, bound = _landing(problem, start, end)
    lo, hi = bounds.cells.boxes((0,) * grid.ndim)
    lo, hi = lo.reshape(-1, 1, grid.ndim), hi.reshape(-1, 1, grid.ndim)
    axis = torch.linspace(0, 1, points, dtype=torch.float64)
    lattice = torch.cartesian_prod(*[axis] * grid.ndim).reshape(1, -1, grid.ndim)
    x = lo + lattice * (hi - lo)
    before = grid.interpolate(start, x.reshape(-1, grid.ndim)).reshape(x.shape[:2])
    for j in range(bounds.controls.shape[0]):
        ok = torch.isfinite(bound[:, j, 0])
        dlo, dhi = bounds.move_lo[:, j], bounds.move_hi[:, j]
        for corner in itertools.product((False, True), repeat=grid.ndim):
            disp = torch.where(torch.tensor(corner), dhi, dlo).unsqueeze(1)
            after = grid.interpolate(end, grid.wrap((x + disp).reshape(-1, grid.ndim))).reshape(x.shape[:2])
            worst = (after.unsqueeze(-1) - multipliers * before.unsqueeze(-1)).max(1).values
            assert bool((worst[ok] <= bound[ok, j] + 1e-9).all()), float((worst - bound[:, j])[ok].max())


def test_the_controls_hopeful_leaves_out_change_no_cells_level():
    """On the double integrator (linear: RK4 is its exact flow) the controls :func:`hopeful` leaves out are
    those whose threshold lies below the cell's least corner: the cells' levels (the greatest threshold, at
    least just below the least corner) are the same with and without them, and some are left out."""
    problem = _small_problem("paper_di3")
    start, end = _random_fields(problem.grid, 9)
    bounds, multipliers, _ = _landing(problem, start, end)
    flat = torch.arange(math.prod(bounds.cells.shape))
    gen = torch.Generator().manual_seed(10)
    next_levels = 0.3 + 0.6 * torch.rand(flat.numel(), generator=gen, dtype=torch.float64)
    kept = hopeful(problem, bounds, start, end, flat, next_levels)
    least = torch.nextafter(bounds.cells.corner_min(start).reshape(-1), torch.tensor(-math.inf, dtype=torch.float64))

    def levels(allowed=None):
        tau = bounds.landing_thresholds(start, end, flat, multipliers, next_levels, 1e-9, allowed)
        return torch.maximum(tau.max(-1).values, least)

    assert bool((~kept & bounds.valid).any()) and bool(kept.any())
    assert torch.equal(levels(kept), levels())


def test_the_held_step_divides_every_window_and_is_the_longest_that_moves_at_most_held_cells():
    """With the held-step values the step divides the greatest span that divides every deadline and the finish
    horizon (DI problem 3: 1 s), with robust mode's values the frame spacing (0.01 s); either is the span over
    the least count whose step moves no state more than ``held_cells`` grid cells."""
    problem = load_problem("paper_di3")
    controls = candidate_controls(problem.dynamics, 5)
    speed = cell_speed(problem, controls)
    for settings, base in ((ProofSettings(), 1.0), (ProofSettings(certificate="grid", held_cells=1.0), 0.01)):
        assert step_base(problem, settings) == pytest.approx(base, rel=1e-12)
        delta = proof_step(problem, controls, settings)
        count = round(base / delta)
        assert base / delta == pytest.approx(count, rel=1e-12)
        assert delta * speed <= settings.held_cells < base / (count - 1) * speed
        for span in [*problem.reach_times, problem.finish_horizon]:
            assert span / delta == pytest.approx(round(span / delta), abs=1e-9)


@pytest.mark.parametrize("name,split,steps", [("paper_di3", 1, 1), ("paper_dubins_pi", 1, 1), ("paper_di3", 3, 1),
                                              ("paper_dubins_pi", 2, 1), ("paper_di3", 1, 8),
                                              ("paper_dubins_pi", 2, 8)])
def test_a_cells_threshold_keeps_its_states_below_it_inside_the_levels_of_the_cells_they_end_in(name, split, steps):
    """For random node fields and a random level per cell, every state sampled in a cell whose value is at most
    the cell's threshold ``tau`` (:meth:`StepBounds.landing_thresholds`) ends, by a fine RK4 path under every
    corner disturbance, where ``V'`` is at most the level of the cell it ends in; and ``tau`` is at least the
    level one bound over all the cell's ends gives (a level per end cell can only prove more) and, with the
    cell's states in parts, at least the unsplit threshold (a part's displacement box and landing sub-boxes lie
    in the cell's), and, with the displacement boxes over sub-steps, at least the threshold of one sub-step."""
    problem = _small_problem(name)
    grid = problem.grid
    start, end = _random_fields(grid, 7)
    bounds, multipliers, bound = _landing(problem, start, end, split, steps)
    cells, flat = bounds.cells, torch.arange(bound.shape[0])
    gen = torch.Generator().manual_seed(8)
    next_levels = 0.3 + 0.6 * torch.rand(flat.numel(), generator=gen, dtype=torch.float64)
    margin = 1e-9
    tau = bounds.landing_thresholds(start, end, flat, multipliers, next_levels, margin)
    one_level = float(next_levels.min())
    room = one_level - margin - bound
    single = torch.where(multipliers > 0, room / multipliers.clamp(min=1e-300),
                         torch.where(room >= 0, torch.inf, -torch.inf)).max(-1).values
    assert bool((tau >= single).all()) and bool(torch.isfinite(tau).any())
    needed, skipped = cells.corner_max(end).reshape(-1) > next_levels - margin, 0
    corners = cells.corner_values(start), cells.corner_values(end)
    for _, _, _, near, best in bounds._pieces(*corners, flat, multipliers, bounds.valid[flat]):  # none skipped
        out = ~needed[near]  # the thresholds skip the pieces that end in these: they pass with lambda = 0
        skipped += int(out.sum())
        assert bool((best[out][:, multipliers == 0] <= (next_levels[near[out]] - margin).unsqueeze(-1)).all())
    assert skipped > 0
    if split > 1 or steps > 1:
        whole, _, _ = _landing(problem, start, end, 1, 1)
        unsplit = whole.landing_thresholds(start, end, flat, multipliers, next_levels, margin)
        assert bool((tau >= unsplit - 1e-12).all()) and bool((tau > unsplit).any())  # sub-steps: the sums' rounding
    lo, _ = cells.boxes((0,) * grid.ndim)
    lo = lo.reshape(-1, grid.ndim)
    samples = 32
    h = torch.tensor(grid.spacings, dtype=torch.float64)
    x = lo.unsqueeze(1) + torch.rand(lo.shape[0], samples, grid.ndim, generator=gen, dtype=torch.float64) * h
    x = x.reshape(-1, grid.ndim)
    rows = flat.repeat_interleave(samples)
    dlo, dhi = problem.dynamics.box("disturbance", x)
    corners = torch.cartesian_prod(*[torch.stack([a, b]) for a, b in zip(dlo, dhi)]).reshape(
        -1, problem.dynamics.disturbance_dim)
    before = grid.interpolate(start, x)
    checked = 0
    for j, u in enumerate(bounds.controls):
        kept = torch.isfinite(tau[rows, j]) & (before <= tau[rows, j])
        checked += int(kept.sum())
        for d in corners:
            y = grid.wrap(_rk4(problem.dynamics, x[kept], u, d, bounds.delta))
            after = grid.interpolate(end, y)
            assert bool((after <= next_levels[cells.cell_of(y)] - margin + 1e-9).all())
    assert checked > 0
