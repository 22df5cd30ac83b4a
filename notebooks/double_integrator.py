# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
# ---

# %% [markdown]
# # Double integrator (paper problem 1): neural value functions against the grid
#
# `x1' = x2`, `x2' = u`, `|u| <= 1`: reach `||x|| <= 0.5` within [0, 1] s, then stabilize to 0,
# avoiding `||x - (0, 1)|| <= 0.5` forever. We
#
# 1. solve the three value functions Algorithm 1 needs on a grid (the ground truth),
# 2. train a SIREN for each (or reuse trained runs),
# 3. compare each network with the grid (reach tube, avoid set, R-CLVF sublevel set),
# 4. compute the RAS set with the neural ACSs, certified state by state by the grid, and compare it
#    with the grid-only RAS set.
#
# Environment: `NEURAL_RAS_QUICK=1` runs a small, fast version (coarse grid, a few training steps:
# the networks are poor, the point is that every cell runs); the default full mode trains with the
# shipped experiment configs (`conf/experiment/paper_di1_*.yaml`) and writes the README figures to
# `notebooks/figures/` (`NEURAL_RAS_FIGURES=<folder>`: elsewhere). `NEURAL_RAS_RUNS=<folder>` reuses
# trained runs `<folder>/<value>/`, `NEURAL_RAS_GRID=<folder>` the grid values `<folder>/<value>.npz`
# that `neural-ras-grid` wrote.
# Run it as a script (`python notebooks/double_integrator.py`) or open it with jupytext.

# %%
import json
import os
import tempfile
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import torch

from neural_ras.certification import certified_run, rclvf_at_network_offset
from neural_ras.certification.neural_runs import margin_of
from neural_ras.certification.settings import NeuralRunSettings
from neural_ras.domain import Grid
from neural_ras.grid.settings import SolverSettings
from neural_ras.grid.value_function import GridValueFunction
from neural_ras.ground_truth import compute_problem_values
from neural_ras.metrics import compare_on_reference, reference_from_value_function, slice_times
from neural_ras.neural.runs import load_neural_values
from neural_ras.plotting.figures import save_figure
from neural_ras.plotting.values import draw_problem_sets
from neural_ras.plotting.verification import plot_ras_overlap, verification_figure
from neural_ras.problem import load_problem
from neural_ras.propagation import PropagationSettings, compute_im_level
from neural_ras.propagation.modes import PaperMode
from neural_ras.workflows.train import train_runs

QUICK = os.environ.get("NEURAL_RAS_QUICK", "0") == "1"
PROBLEM = "paper_di1"
GRID_SHAPE = [41, 41] if QUICK else [201, 201]
CANDIDATE_SHAPE = (21, 21) if QUICK else (101, 101)
ACCURACY = "medium" if QUICK else "high"
HERE = Path(__file__).resolve().parent if "__file__" in globals() else Path.cwd()
FIGURES = Path(os.environ.get("NEURAL_RAS_FIGURES") or (tempfile.mkdtemp() if QUICK else HERE / "figures"))
FIGURES.mkdir(parents=True, exist_ok=True)
torch.set_num_threads(2)

# %% [markdown]
# ## 1. Grid values (ground truth)

# %%
grid_dir = Path(os.environ["NEURAL_RAS_GRID"]) if os.environ.get("NEURAL_RAS_GRID") else None
if grid_dir is not None:
    grid_values = {p.stem: GridValueFunction.load(p) for p in sorted(grid_dir.glob("*.npz"))}
    GRID_SHAPE = list(grid_values["rclvf"].grid.shape)
problem = load_problem(PROBLEM, {"shape": GRID_SHAPE})
if grid_dir is None:
    grid_values = compute_problem_values(problem, SolverSettings(accuracy=ACCURACY))
grid_values = {name: grid_values[name] for name in PaperMode(problem).value_names()}
for name, vf in grid_values.items():
    print(f"{name}: {vf.kind}, frames {vf.values.shape[0]}, {vf.meta.get('seconds', 0):.1f} s")

# %% [markdown]
# ## 2. Networks
#
# Quick mode trains each value for a few steps without a validation reference; the R-CLVF offset
# `a` is taken from the grid R-CLVF, as `neural-ras-train` does when it has a reference.

# %%
runs = Path(os.environ["NEURAL_RAS_RUNS"]) if os.environ.get("NEURAL_RAS_RUNS") else None
if runs is None:
    runs = Path(tempfile.mkdtemp()) / PROBLEM
    quick = ["trainer.max_steps=40", "trainer.val_check_interval=20", "sampler.batch_size=512",
             "sampler.curriculum_steps=20", "validation.reference=none", "logger=csv", "plot=false"]
    common = ["trainer.enable_progress_bar=false", *(quick if QUICK else [])]
    offset = [f"value_settings.rclvf_offset={grid_values['rclvf'].meta['a']}"]
    train_runs(PROBLEM, runs, PaperMode(problem).value_names(), common, per_value={"rclvf": offset})
neural_values = load_neural_values(problem, runs, names=PaperMode(problem).value_names())
# reused networks keep the R-CLVF offset a of their training reference: the grid R-CLVF is solved again
# at that a when it differs, so that the comparison below is of one function
grid_values = rclvf_at_network_offset(problem, grid_values, neural_values, SolverSettings(accuracy=ACCURACY))
print(f"R-CLVF offset a = {grid_values['rclvf'].meta['a']:.4g}")

# %% [markdown]
# ## 3. Each network against the grid
#
# Level 0 for the reach tube and the avoid set; for the R-CLVF the `I_M` level of the grid (the
# largest sublevel set clear of the obstacle). *False safe* is the share of nodes the network
# calls good and the grid does not.

# %%
levels = {"rclvf": compute_im_level(problem, grid_values["rclvf"])}
metrics = {}
for name, net in neural_values.items():
    grid_vf = grid_values[name]
    times = slice_times(grid_vf.horizon, 3)
    reference = reference_from_value_function(grid_vf, problem.grid, times, level=levels.get(name, 0.0), name=name)
    report = compare_on_reference(net, reference)
    metrics[name] = report.summary()
    neural = torch.stack(
        [torch.as_tensor(net.value(problem.grid.states().reshape(-1, 2), t)).reshape(problem.grid.shape)
         for t in reference.times]
    )
    save_figure(verification_figure(reference, neural, f"{PROBLEM}: {name}"), FIGURES / f"di1_{name}.png")
print(json.dumps(metrics, indent=1))

# %% [markdown]
# ## 4. RAS sets: neural ACSs certified by the grid, against the grid-only set

# %%
candidates = Grid(problem.grid.lo, problem.grid.hi, CANDIDATE_SHAPE)
states = candidates.states().reshape(-1, 2)
settings = PropagationSettings(mode="paper", stabilize_budget=10.0 if QUICK else 30.0)
# the sampling buffer and neural stabilize rate of `neural-ras-ras source=neural` (NeuralRunSettings)
options = NeuralRunSettings()
margin, rate = margin_of(problem, neural_values, grid_values, settings, options), options.stabilize_rate
out = certified_run(problem, neural_values, grid_values, states, settings=settings, margin=margin, stabilize_rate=rate)
print(json.dumps(out.report.to_json(), indent=1))

fig, ax = plt.subplots(figsize=(5.5, 5))
plot_ras_overlap(candidates, out.grid_result.accepted, out.result.accepted, ax=ax)
draw_problem_sets(problem, ax)
ax.set_title(f"{PROBLEM}: certified neural RAS set vs grid (IoU {out.report.iou:.3f})")
save_figure(fig, FIGURES / "di1_ras.png")
print("figures in", FIGURES)
