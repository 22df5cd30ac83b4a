# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
# ---

# %% [markdown]
# # Dubins car (paper section VI-B): neural value functions against the grid
#
# `x1' = cos x3 + d1`, `x2' = sin x3 + d2`, `x3' = u`, `|u| <= pi` (the bound of the authors' code: with
# the paper's `|u| <= 1` CPU grids give the R-CLVF no `I_M`, see `conf/problem/paper_dubins_pi.yaml`),
# `|d_i| <= 0.2`: reach the disc at
# (0, 3) within [0, 5] s, then the disc at (3.5, 3.5) within [5, 13] s, stabilize to (3.5, 3.5, any
# heading), avoiding a disc and a box forever. Four value functions (two reach tubes, the forever
# avoid set, the R-CLVF on the planar distance), each solved on a grid and learnt by a SIREN
# (heading encoded as (sin, cos)); then the RAS set with the neural ACSs, certified by the grid.
#
# Environment: `NEURAL_RAS_QUICK=1` runs a small, fast version (coarse grid, a few training steps);
# the default full mode trains with the shipped `conf/experiment/paper_dubins_pi_*.yaml` (13-22
# CPU minutes each) and writes its figures to `notebooks/figures/` (`NEURAL_RAS_FIGURES=<folder>`:
# elsewhere). `NEURAL_RAS_RUNS=<folder>` reuses trained runs `<folder>/<value>/`,
# `NEURAL_RAS_GRID=<folder>` the grid values `<folder>/<value>.npz` that `neural-ras-grid` wrote.
# Run it as a script or open it with jupytext.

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
from neural_ras.propagation import EmptyIMError, PropagationSettings, compute_im_level
from neural_ras.propagation.modes import PaperMode
from neural_ras.workflows.train import train_runs

QUICK = os.environ.get("NEURAL_RAS_QUICK", "0") == "1"
PROBLEM = "paper_dubins_pi"  # |u| <= pi as in the authors' code; with |u| <= 1 CPU grids give no I_M (see its YAML)
GRID_SHAPE = [25, 25, 15] if QUICK else None  # full mode: the problem's 113 x 113 x 51
CANDIDATE_SHAPE = (7, 7, 5) if QUICK else (36, 36, 18)
ACCURACY = "low" if QUICK else "high"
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
problem = load_problem(PROBLEM, {"shape": GRID_SHAPE} if GRID_SHAPE else None)
if grid_dir is None:
    grid_values = compute_problem_values(problem, SolverSettings(accuracy=ACCURACY))
grid_values = {name: grid_values[name] for name in PaperMode(problem).value_names()}
for name, vf in grid_values.items():
    print(f"{name}: {vf.kind}, frames {vf.values.shape[0]}, {vf.meta.get('seconds', 0):.1f} s")

# %% [markdown]
# ## 2. Networks
#
# Each value trains with its shipped experiment config (`conf/experiment/paper_dubins_pi_<value>.yaml`;
# the R-CLVF with the problem's offset a = 1.2). Quick mode cuts it to a few steps without a
# validation reference; full mode validates against the grid values of `NEURAL_RAS_GRID` when given
# (else each config solves its own reference).

# %%
runs = Path(os.environ["NEURAL_RAS_RUNS"]) if os.environ.get("NEURAL_RAS_RUNS") else None
if runs is None:
    runs = Path(tempfile.mkdtemp()) / PROBLEM
    quick = ["trainer.max_steps=30", "trainer.val_check_interval=15", "sampler.batch_size=256",
             "sampler.curriculum_steps=20", "validation.reference=none", "logger=csv", "plot=false"]
    common = ["trainer.enable_progress_bar=false", *(quick if QUICK else [])]
    per_value = None
    if grid_dir is not None and not QUICK:
        per_value = {n: ["validation.reference=file", f"validation.path={grid_dir / f'{n}.npz'}"]
                     for n in PaperMode(problem).value_names()}
    train_runs(PROBLEM, runs, PaperMode(problem).value_names(), common, per_value=per_value)
neural_values = load_neural_values(problem, runs, names=PaperMode(problem).value_names())
# reused networks keep the R-CLVF offset a of their training reference: the grid R-CLVF is solved again
# at that a when it differs, so that the comparison below is of one function
grid_values = rclvf_at_network_offset(problem, grid_values, neural_values, SolverSettings(accuracy=ACCURACY))
print(f"R-CLVF offset a = {grid_values['rclvf'].meta['a']:.4g}")

# %% [markdown]
# ## 3. Each network against the grid
#
# Level 0 for the reach tubes and the avoid set; for the R-CLVF the `I_M` level of the grid (the
# largest sublevel set clear of the obstacle). *False safe* is the share of nodes the network
# calls good and the grid does not.

# %%
try:
    im_level = compute_im_level(problem, grid_values["rclvf"])
except EmptyIMError as err:  # a grid too coarse for the R-CLVF loses its SRCIS (quick mode): no I_M, no RAS set
    im_level = None
    print(err)
levels = {"rclvf": 0.0 if im_level is None else im_level}
metrics = {}
for name, net in neural_values.items():
    grid_vf = grid_values[name]
    times = slice_times(grid_vf.horizon, 3)
    reference = reference_from_value_function(grid_vf, problem.grid, times, level=levels.get(name, 0.0), name=name)
    report = compare_on_reference(net, reference)
    metrics[name] = report.summary()
    neural = torch.stack(
        [torch.as_tensor(net.value(problem.grid.states().reshape(-1, 3), t)).reshape(problem.grid.shape)
         for t in reference.times]
    )
    save_figure(verification_figure(reference, neural, f"{PROBLEM}: {name}"), FIGURES / f"dubins_{name}.png")
print(json.dumps(metrics, indent=1))

# %% [markdown]
# ## 4. RAS sets: neural ACSs certified by the grid, against the grid-only set

# %%
out = None
if im_level is None:
    print("no I_M on this grid, so Algorithm 1 certifies nothing: refine the grid")
else:
    base = problem.candidate_grid()
    candidates = Grid(base.lo, base.hi, CANDIDATE_SHAPE, base.periodic_dims)
    states = candidates.states().reshape(-1, 3)
    settings = PropagationSettings(mode="paper", stabilize_budget=10.0 if QUICK else 30.0)
    # the sampling buffer and neural stabilize rate of `neural-ras-ras source=neural` (NeuralRunSettings); the
    # grid's I_M finishes the states, so a network R-CLVF without an I_M of its own still drives them there
    options = NeuralRunSettings()
    margin, rate = margin_of(problem, neural_values, grid_values, settings, options), options.stabilize_rate
    out = certified_run(problem, neural_values, grid_values, states, settings=settings, margin=margin,
        stabilize_rate=rate)
if out is not None:
    print(json.dumps(out.report.to_json(), indent=1))
    fig, ax = plt.subplots(figsize=(5.5, 5))
    plot_ras_overlap(candidates, out.grid_result.accepted, out.result.accepted, ax=ax)
    draw_problem_sets(problem, ax)
    ax.set_title(f"{PROBLEM}: certified neural RAS set vs grid (IoU {out.report.iou:.3f})")
    save_figure(fig, FIGURES / "dubins_ras.png")
print("figures in", FIGURES)
