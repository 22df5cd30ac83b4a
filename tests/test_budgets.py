"""Every long computation is bounded before it starts: Algorithm 1's steps, a training's points, and the memory of
the values, candidates, propagation batch, gate and training batch, refused naming the setting that shrinks
them; the estimates agree with what a run takes (peak resident size) within a factor."""

from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
import textwrap
import time

import pytest
import torch
from hydra import compose, initialize_config_dir
from test_propagation import cart_problem, cart_values
from train_configs import compose_train

from neural_ras.budgets import MAX_STEPS, Need, check_memory
from neural_ras.configs import config_dir
from neural_ras.grid.storage import ValueStorage
from neural_ras.problem import load_problem
from neural_ras.propagation import PropagationSettings, propagate
from neural_ras.runtime import Runtime
from neural_ras.workflows.budgets import value_needs
from neural_ras.workflows.grid import run_grid
from neural_ras.workflows.ras import run_ras
from neural_ras.workflows.train import train

GIB = 2**30
pytestmark = pytest.mark.usefixtures("one_thread")


def _cfg(tool: str, tmp_path, *overrides: str):
    with initialize_config_dir(version_base="1.3", config_dir=str(config_dir())):
        return compose(config_name=tool, overrides=[f"output_dir={tmp_path / 'out'}", "plot=false", *overrides])


def _peak() -> int:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def test_a_tiny_step_is_refused_before_anything_is_solved(tmp_path) -> None:
    cfg = _cfg("ras", tmp_path, "problem=cart1d_disturbed", "grid.shape=[101]", "ras.delta=1e-9",
               f"grid_dir={tmp_path / 'grid'}")
    start = time.perf_counter()
    with pytest.raises(ValueError, match=r"Algorithm 1 would take 3\.5e\+09 steps, more than the bound of 1e\+06 "
                                         r"\(neural_ras\.budgets\); raise ras\.delta"):
        run_ras(cfg)
    assert time.perf_counter() - start < 10 and not (tmp_path / "grid").exists() and not (tmp_path / "out").exists()
    with pytest.raises(ValueError, match=r"raise the step delta=1e-09 \(PropagationSettings\.delta"):
        propagate(cart_problem(), cart_values(), torch.zeros(1, 1, dtype=torch.float64),
                  settings=PropagationSettings(delta=1e-9))
    assert MAX_STEPS == 1_000_000


@pytest.mark.parametrize(("tool", "overrides", "setting"), [
    ("grid", ["problem=paper_di1", "grid.shape=[20000,20000]"], "grid.shape"),
    ("ras", ["problem=paper_di1", "candidates.shape=[100000,100000]"], "candidates.shape"),
    ("ras", ["problem=cart1d_disturbed", "grid.shape=[101]", "gate.scenario_runs=1000000000"], "gate.scenario_runs"),
])
def test_an_oversized_request_is_refused_before_it_allocates(tool, overrides, setting, tmp_path) -> None:
    cfg = _cfg(tool, tmp_path, *overrides, f"grid_dir={tmp_path / 'grid'}" if tool == "ras" else "progress=false")
    before = _peak()
    with pytest.raises(ValueError, match=rf"needs about .* of memory \(.*\), more than the 4 GiB available "
                                         rf"\(runtime\.memory_limit\); shrink {setting}"):
        (run_grid if tool == "grid" else run_ras)(cfg, Runtime(memory_limit=4 * GIB))
    assert _peak() - before < 200 * 2**20, "refused before allocating"
    assert not (tmp_path / "out").exists() and not (tmp_path / "grid").exists()


def test_a_training_too_large_is_refused_naming_the_setting(tmp_path) -> None:
    tiny = ["problem=cart1d", "validation.reference=none", "plot=false", f"output_dir={tmp_path / 'run'}"]
    with pytest.raises(ValueError, match=r"a training step of 1000000000 points needs about .* GiB .* shrink "
                                         r"sampler\.batch_size"):
        train(compose_train([*tiny, "sampler.batch_size=1000000000"]), Runtime(memory_limit=4 * GIB))
    with pytest.raises(ValueError, match=r"the training would take 4\.1e\+10 collocation points, more than the "
                                         r"bound of 1e\+10 .*shrink trainer\.max_steps or sampler\.batch_size"):
        train(compose_train([*tiny, "trainer.max_steps=10000000"]), Runtime())
    assert not (tmp_path / "run").exists()


def test_the_cli_refuses_a_grid_the_machine_cannot_hold(tmp_path) -> None:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MPLBACKEND": "Agg"}
    env.pop("HYDRA_FULL_ERROR", None)
    cmd = [sys.executable, "-m", "neural_ras.cli.grid", "problem=paper_di1", "grid.shape=[20000,20000]",
           f"output_dir={tmp_path / 'grid'}"]
    start = time.perf_counter()
    res = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=120)
    assert res.returncode == 2 and time.perf_counter() - start < 60, res.stderr[-2000:]
    (line,) = res.stderr.strip().splitlines()
    assert line.startswith("neural-ras-grid: error: solving paper_di1's ") and "available" in line
    assert line.endswith("shrink grid.shape") and not (tmp_path / "grid").exists()


def test_check_memory_names_the_largest_part() -> None:
    needs = [Need("values", 3 * GIB, "grid.shape"), Need("batch", 5 * GIB, "candidates.shape")]
    assert check_memory(needs, 16 * GIB, "a run") == 8 * GIB and check_memory(needs, None, "a run") == 8 * GIB
    with pytest.raises(ValueError, match=r"a run needs about 8 GiB of memory \(values 3 GiB, batch 5 GiB\), more "
                                         r"than the 6 GiB available \(runtime\.memory_limit\); shrink candidates"):
        check_memory(needs, 6 * GIB, "a run")


MEASURE = textwrap.dedent("""
    import json, sys
    import torch
    torch.set_num_threads(1)
    from neural_ras.budgets import row_bytes, solve_bytes, value_frames
    from neural_ras.grid.settings import SolverSettings
    from neural_ras.ground_truth import compute_problem_values, solve_value
    from neural_ras.problem import load_problem
    from neural_ras.propagation import propagate
    from neural_ras.runtime import Runtime
    def status(key):  # this process's own sizes (ru_maxrss would start at the parent's peak)
        for line in open("/proc/self/status"):
            if line.startswith(key + ":"):
                return int(line.split()[1]) * 1024
    def start():  # reset the peak to the current size
        with open("/proc/self/clear_refs", "w") as fh:
            fh.write("5")
        return status("VmRSS")
    def peak():
        return status("VmHWM")
    if sys.argv[1] == "solve":  # a reach tube of 101 frames on 121 x 121 nodes
        problem = load_problem("paper_di1", {"shape": [121, 121]})
        base = start()
        solve_value(problem, "reach_1", SolverSettings(accuracy="medium"), runtime=Runtime(compile=False))
        estimate = solve_bytes(value_frames(problem, "reach_1"), problem.grid.num_nodes, 2)
    else:  # Algorithm 1 on 200000 candidates of the cart (its two values small beside them)
        problem = load_problem("cart1d", {"shape": [61]})
        values = compute_problem_values(problem, SolverSettings(accuracy="medium"), runtime=Runtime(compile=False))
        states = torch.linspace(-1.9, 1.9, 200_000, dtype=torch.float64).unsqueeze(-1)
        base = start()
        propagate(problem, values, states)
        estimate = states.shape[0] * row_bytes(1, 1, 0, len(values), 2)
    print(json.dumps({"measured": peak() - base, "estimate": estimate}))
""")


@pytest.mark.skipif(not os.path.exists("/proc/self/clear_refs"), reason="measures through Linux' /proc")
@pytest.mark.parametrize("case", ["solve", "propagate"])
def test_the_estimates_agree_with_the_peak_resident_size(case) -> None:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    res = subprocess.run([sys.executable, "-W", "ignore", "-c", MEASURE, case], env=env, capture_output=True,
                         text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    sizes = json.loads(res.stdout.strip().splitlines()[-1])
    assert sizes["measured"] > 10 * 2**20, sizes  # large enough to measure
    assert sizes["measured"] / 2 <= sizes["estimate"] <= 3 * sizes["measured"], sizes


def test_the_values_estimate_follows_their_storage():
    """Node values alone (per-frame gradients, a few packed frames cached) against every frame packed with its
    gradients: the stored estimate is (1 + n) times the node values, float32 halves them."""
    problem = load_problem("paper_dubins_pi")
    names = ["chain_1", "chain_2", "finish", "rclvf"]
    need = {(d, g): value_needs(problem, names, "grid.shape", ValueStorage(dtype=d, gradients=g))[0].nbytes
            for d, g in [("float64", "stored"), ("float64", "per_frame"), ("float32", "per_frame")]}
    nodes, n = problem.grid.num_nodes, 3
    cache = len(names) * ValueStorage().frame_cache * nodes * (n + 1) * 8
    assert need[("float64", "stored")] == (n + 1) * (need[("float64", "per_frame")] - cache)
    assert need[("float32", "per_frame")] - cache == (need[("float64", "per_frame")] - cache) // 2
