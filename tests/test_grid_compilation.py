"""The shared grid stage and ``compile="auto"``: one stage for every kind equals the per-kind steps it replaced
bit for bit, the cost model decides when compiling pays back, and the persistent cache index knows warm graphs."""

from __future__ import annotations

import contextlib
import math
from collections import OrderedDict
from collections.abc import Callable

import pytest
import torch
from torch import Tensor

from neural_ras.domain import Grid
from neural_ras.dynamics import Cart1D, ControlAffineDynamics, DoubleIntegrator, Dubins3D
from neural_ras.grid import compilation, packing, steps
from neural_ras.grid.hamiltonian import GridHamiltonian
from neural_ras.grid.runs import expected_steps, run_converged
from neural_ras.grid.schemes import get_scheme
from neural_ras.grid.settings import SolverSettings
from neural_ras.grid.solver import solve_reach_tube
from neural_ras.grid.time_integration import RK_STAGE_WEIGHTS
from neural_ras.ground_truth import compute_problem_values
from neural_ras.problem import load_problem
from neural_ras.runtime import Runtime

EAGER = Runtime(compile=False)

CASES = {
    "cart": (Cart1D(), Grid((-2.0,), (2.0,), (41,))),
    "double_integrator": (DoubleIntegrator(disturbance_bound=0.2), Grid((-2.0, -2.0), (2.0, 2.0), (17, 19))),
    "dubins": (Dubins3D(), Grid((-3.0, -3.0, -math.pi), (3.0, 3.0, math.pi), (9, 10, 8), (2,))),
}
KINDS = ("upper", "lower", "between", "rclvf")


def _reference_step(dynamics: ControlAffineDynamics, grid: Grid, scheme: str, order: int, post: str,
                    gamma: float) -> Callable[..., Tensor]:
    """The per-kind step the shared stage replaced: ``gamma`` a Python constant of the right-hand side, the
    stages unrolled with Python weights and the kind's post-processing written out."""
    ham = GridHamiltonian(dynamics, grid, "global", torch.float64, "cpu")
    derivative = get_scheme(scheme).function

    def rhs(values: Tensor) -> Tensor:
        pairs = [derivative(values, d, grid.spacings[d], grid.is_periodic(d)) for d in range(grid.ndim)]
        out = ham.lax_friedrichs([p[0] for p in pairs], [p[1] for p in pairs])
        return out + gamma * values if gamma != 0.0 else out

    def step(values: Tensor, dt: Tensor, *fields: Tensor) -> Tensor:
        current = values
        for a in RK_STAGE_WEIGHTS[order]:
            euler = current + dt * rhs(current)
            current = euler if a == 0.0 else a * values + (1.0 - a) * euler
        if post == "upper":
            return torch.minimum(current, fields[0])
        if post == "lower":
            return torch.maximum(current, fields[0])
        return torch.maximum(fields[1], torch.minimum(fields[0], current))

    return step


def _fields(grid: Grid) -> tuple[Tensor, Tensor]:
    """A target-like ``r`` and an obstacle-like ``c`` with kinks and exact zeros on the grid."""
    x = grid.states()
    r = x.norm(dim=-1) - 1.0
    c = 0.5 - (x[..., 0] - 0.5).abs()
    return r, c


def _runs(kind: str, r: Tensor, c: Tensor) -> tuple[tuple[Tensor, ...], dict, float, Tensor]:
    """(reference fields, shared-step bounds, gamma, initial values) of one kind."""
    if kind == "upper":
        return (r,), {"lower": None, "upper": r}, 0.0, r
    if kind == "lower":
        return (c,), {"lower": c, "upper": None}, 0.0, c
    if kind == "between":
        return (r, c), {"lower": c, "upper": r}, 0.0, torch.maximum(r, c)
    return (r,), {"lower": r, "upper": None}, 0.3, r


@pytest.mark.parametrize("case", list(CASES))
@pytest.mark.parametrize("accuracy", ["low", "medium", "high", "very_high"])
def test_the_shared_stage_equals_the_per_kind_steps_bit_for_bit(case, accuracy):
    """Every kind (reach ``min(V, r)``, avoid ``max(V, c)``, reach-avoid, the R-CLVF's ``gamma V``) and every
    TVD-RK order through one stage with tensor weights, gamma and bounds: the same bits, step after step."""
    dynamics, grid = CASES[case]
    settings = SolverSettings(accuracy=accuracy)
    r, c = _fields(grid)
    moved = set()
    for kind in KINDS:
        fields, bounds, gamma, initial = _runs(kind, r, c)
        post = "lower" if kind == "rclvf" else kind
        ref = _reference_step(dynamics, grid, settings.resolved_scheme, settings.resolved_rk_order, post, gamma)
        integ = steps.integrator(dynamics, grid, settings, runtime=EAGER, gamma=gamma, **bounds)
        ours, theirs = initial, initial
        for _ in range(4):
            ours = integ.step(ours, torch.tensor([integ.max_dt], dtype=torch.float64))
            theirs = ref(theirs, torch.tensor(integ.max_dt, dtype=torch.float64), *fields)
            assert torch.equal(ours, theirs), (case, accuracy, kind)
        if not torch.equal(ours, initial):
            moved.add(kind)
        assert not integ.compiled
    assert {"upper", "between", "rclvf"} <= moved  # (the cart's avoid value of c is c itself)


@pytest.mark.filterwarnings("ignore:R-CLVF offset pass")
def test_one_stage_is_built_for_every_kind_of_a_problem(monkeypatch, tmp_path):
    """Reach, avoid-forever, the R-CLVF (both passes) and reach-avoid of one problem share one stage: with
    ``compile=True`` it is compiled once; the solved values pack no gradient until a frame is read, and then
    the grid's gradient packer is compiled once for all of them (a stand-in for torch.compile counts the
    calls)."""
    compiled: list[str] = []

    def fake_compile(fn, **kwargs):
        compiled.append(fn.__name__)
        return fn

    monkeypatch.setattr(torch, "compile", fake_compile)
    monkeypatch.setattr(compilation, "one_shot_inductor", lambda runtime: contextlib.nullcontext())
    monkeypatch.setattr(packing, "_PACKERS", OrderedDict())
    problem = load_problem("paper_di1", {"shape": [21, 23]})
    settings = SolverSettings(accuracy="low", convergence_tol=1e-2, max_horizon=3.0)
    runtime = Runtime(compile=True, cache_dir=str(tmp_path))
    values = compute_problem_values(problem, settings, reach_avoid=True, runtime=runtime)
    assert compiled == ["stage"]
    assert list(values) == ["reach_1", "avoid_forever", "rclvf", "reach_avoid"]
    for vf in values.values():
        vf.packed_at(0)
    assert sorted(compiled) == ["<lambda>", "stage"]
    for name, vf in values.items():
        meta = vf.meta
        assert meta["compiled"] is True and meta["pack_compiled"] is False, name
        assert meta["step_seconds"] > 0 and meta["compile_seconds"] >= 0, name
        assert meta["seconds"] >= meta["step_seconds"] + meta["compile_seconds"] + meta["pack_seconds"] - 1e-9
    assert values["reach_1"].meta["compile_decision"]["compiled_at_step"] == 0


def _patch_costs(monkeypatch, *, eager: float, compiled: float, compile_s: float) -> list[int]:
    """Model the step and compile costs as given; compiling records the step it happened at (no real compile)."""
    compiled_at: list[int] = []
    monkeypatch.setattr(compilation, "step_costs", lambda *args: (eager, compiled))
    monkeypatch.setattr(compilation, "compile_seconds", lambda scheme, ndim, cache: compile_s)

    def fake_compile(self, like, runtime):
        self.compiled = self.eager
        self.threads.add(torch.get_num_threads())
        compiled_at.append(1)
        return True, 0.0, "cold"

    monkeypatch.setattr(steps.SharedStage, "compile", fake_compile)
    return compiled_at


def _fresh_cart() -> tuple[Cart1D, Grid, Tensor]:
    grid = Grid((-2.0,), (2.0,), (41,))
    return Cart1D(), grid, grid.axis(0).abs() - 0.5


def test_auto_compiles_a_finite_run_only_when_it_pays_back(monkeypatch):
    """A finite run knows its steps (here 40): compile when 40 eager steps cost more than compiling and 40
    compiled steps, not otherwise; ``True`` / ``False`` force it."""
    for compile_s, mode, expected in [(1.0, "auto", True), (5.0, "auto", False), (5.0, True, True),
                                      (0.0, False, False)]:
        compiled_at = _patch_costs(monkeypatch, eager=0.1, compiled=0.0, compile_s=compile_s)
        dynamics, grid, r = _fresh_cart()
        vf = solve_reach_tube(dynamics, grid, r, horizon=1.0, frame_dt=0.5, settings=SolverSettings(accuracy="low"),
                              runtime=Runtime(compile=mode))
        steps_taken = vf.meta["steps"]
        assert steps_taken == 40  # CFL step 0.025 s: the cart's |x + u| <= 3, dx = 0.1, cfl 0.75
        assert vf.meta["compiled"] is expected and bool(compiled_at) is expected, (compile_s, mode)
        if mode == "auto":
            assert vf.meta["compile_decision"]["planned_steps"] == steps_taken
            assert compilation.pays_back(compilation.CompileCosts(0.1, 0.0, compile_s, "cold"), 40) is expected


def test_auto_compiles_a_converged_run_once_its_eager_steps_would_have_paid(monkeypatch):
    """A converged run does not know its steps: it plans one check interval, then after each interval as many
    steps again as it has taken, so it compiles at the first interval whose steps pay for the compile."""
    _patch_costs(monkeypatch, eager=0.01, compiled=0.0, compile_s=1.0)  # pays back from 100 steps on
    dynamics, grid, r = _fresh_cart()
    settings = SolverSettings(accuracy="low", max_horizon=6.0)
    run = run_converged(dynamics, grid, r, floor=r, check_dt=1.0, settings=settings, runtime=Runtime(),
                        kind="avoid_forever", progress=False, measure=lambda new, old, frozen: math.inf)
    assert run.integ.compiled and not run.converged and run.steps == 240  # 6 intervals of 40 steps
    assert run.integ.decision["compiled_at_step"] == 120  # after 40 and 80 steps it does not pay, after 120 it does


def test_a_converged_run_expects_the_steps_its_falling_change_rate_leaves():
    """Rates falling 10x per interval reach the tolerance 1e-4 from 1e-3 in one more interval; halving from
    5e-3, in log2(50) = 5.6; a rate that does not fall expects as many steps again as taken (one interval at
    least), and nothing beyond what the horizon leaves."""
    assert expected_steps([1e-2, 1e-3], 1e-4, 40, 80, 1000) == pytest.approx(40)
    assert expected_steps([1e-2, 5e-3], 1e-4, 40, 80, 1000) == pytest.approx(40 * math.log2(50))
    assert expected_steps([1e-2, 5e-3], 1e-4, 40, 80, 120) == 120
    assert expected_steps([1e-3, 2e-3], 1e-4, 40, 80, 1000) == 80
    assert expected_steps([], 1e-4, 40, 0, 1000) == 40


def test_pays_back_and_break_even_follow_the_cost_model():
    costs = compilation.CompileCosts(eager_s=0.02, compiled_s=0.002, compile_s=9.0, cache="cold")
    assert compilation.break_even(costs) == pytest.approx(500.0)
    assert not compilation.pays_back(costs, 499) and compilation.pays_back(costs, 501)
    assert compilation.break_even(compilation.CompileCosts(0.01, 0.02, 1.0, "warm")) == math.inf
    assert not compilation.pays_back(compilation.CompileCosts(0.01, 0.02, 0.0, "warm"), 10**9)
    eager, compiled = compilation.step_costs("weno5", 3, 2, 401 * 401)
    assert 0.5 < eager < 1.5 and compiled < eager / 20  # 401^2 WENO5 + TVD-RK3: about 0.8 s eager, 40x faster
    assert compilation.compile_seconds("weno5", 2, "warm") < compilation.compile_seconds("weno5", 2, "cold")
    assert compilation.compile_seconds("eno2", 2, "cold") < compilation.compile_seconds("weno5", 2, "cold")
    assert compilation.step_costs("weno5", 3, 2, 10_000)[0] > compilation.step_costs("eno2", 2, 2, 10_000)[0]


def test_the_cache_index_remembers_compiled_graphs(tmp_path, monkeypatch):
    runtime = Runtime(cache_dir=str(tmp_path / "inductor"))
    key = compilation.graph_key("stage", (41,), "weno5")
    assert key == compilation.graph_key("stage", (41,), "weno5") != compilation.graph_key("stage", (43,), "weno5")
    assert compilation.cache_state(key, runtime) == "cold"
    compilation.record_compile(key, 12.5, "cold", runtime)
    compilation.record_compile(key, 2.25, "warm", runtime)
    assert compilation.cache_state(key, runtime) == "warm"
    assert (tmp_path / "inductor" / compilation.INDEX_NAME).is_file()
    assert compilation.cache_state(key, Runtime(cache_dir=str(tmp_path / "other"))) == "cold"
    monkeypatch.setenv("TORCHINDUCTOR_CACHE_DIR", str(tmp_path / "inductor"))
    assert compilation.cache_state(key, Runtime()) == "warm"  # no folder of its own: inductor's
    (tmp_path / "inductor" / compilation.INDEX_NAME).write_text("not json")
    assert compilation.cache_state(key, runtime) == "cold"  # an unreadable index knows nothing


def test_a_stage_compiled_on_one_thread_count_compiles_again_on_another_and_says_so(monkeypatch):
    """dynamo guards on torch's thread count: a run on a count the stage was not compiled for plans a compile
    (the cost model weighs it, ``compile_seconds`` records it) instead of retracing unseen inside its steps."""
    compiled_at = _patch_costs(monkeypatch, eager=0.1, compiled=0.0, compile_s=1.0)
    dynamics, grid, r = _fresh_cart()
    settings = SolverSettings(accuracy="low")
    for threads, compiles in ((1, 1), (1, 1), (2, 2), (1, 2), (2, 2)):
        before = len(compiled_at)
        vf = solve_reach_tube(dynamics, grid, r, horizon=1.0, frame_dt=0.5, settings=settings,
                              runtime=Runtime(threads=threads))
        assert len(compiled_at) == compiles, threads
        assert vf.meta["compiled"] and vf.meta["threads"] == threads
        assert ("modelled" in vf.meta["compile_decision"]) == (compiles > before), threads


@pytest.mark.slow
def test_the_compiled_shared_stage_equals_the_compiled_per_kind_steps_and_eager():
    """Where torch.compile works: the compiled shared stage gives the bits of each compiled per-kind step (and of
    the eager stage) on the cart; four per-kind compiles and one shared one (minutes with a cold cache)."""
    dynamics, grid = CASES["cart"]
    settings = SolverSettings(accuracy="very_high")
    r, c = _fields(grid)
    for kind in KINDS:
        fields, bounds, gamma, initial = _runs(kind, r, c)
        post = "lower" if kind == "rclvf" else kind
        integ = steps.integrator(dynamics, grid, settings, runtime=Runtime(compile=True), gamma=gamma, **bounds)
        integ.plan(1)
        if not integ.compiled:
            pytest.skip("torch.compile is unavailable here (the solver fell back to eager stages)")
        eager = steps.integrator(dynamics, grid, settings, runtime=EAGER, gamma=gamma, **bounds)
        dt = torch.tensor(integ.max_dt, dtype=torch.float64)
        ref = torch.compile(compilation.fresh_function(_reference_step(dynamics, grid, "weno5", 3, post, gamma)))
        ours, theirs, plain = initial.clone(), initial.clone(), initial.clone()
        for _ in range(3):
            ours = integ.step(ours, dt.reshape(1))
            with compilation.one_shot_inductor(Runtime()):
                theirs = ref(theirs, dt, *fields)
            plain = eager.step(plain, dt.reshape(1))
            assert torch.equal(ours, theirs) and torch.equal(ours, plain), kind
