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
import torch

import neural_ras as nr

QUICK = os.environ.get("NEURAL_RAS_QUICK", "0") == "1"
PROBLEM = "paper_dubins_pi"  # |u| <= pi as in the authors' code; with |u| <= 1 CPU grids give no I_M (see its YAML)
GRID_SHAPE = [25, 25, 15] if QUICK else None  # full mode: the problem's 113 x 113 x 51
CANDIDATE_SHAPE = (7, 7, 5) if QUICK else (36, 36, 18)
SOLVER = nr.SolverSettings(accuracy="low" if QUICK else "high")
HERE = Path(__file__).resolve().parent if "__file__" in globals() else Path.cwd()
FIGURES = Path(os.environ.get("NEURAL_RAS_FIGURES") or (tempfile.mkdtemp() if QUICK else HERE / "figures"))
FIGURES.mkdir(parents=True, exist_ok=True)
torch.set_num_threads(2)

# %% [markdown]
# ## 1. Grid values (ground truth)

# %%
grid_dir = Path(os.environ["NEURAL_RAS_GRID"]) if os.environ.get("NEURAL_RAS_GRID") else None
problem = nr.load_problem(PROBLEM, grid={"shape": GRID_SHAPE} if GRID_SHAPE else None)
# files of neural-ras-grid were solved with its default settings; without them, SOLVER's
grid_values = nr.solve(problem, "paper", solver=None if grid_dir else SOLVER, folder=grid_dir)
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
                     for n in grid_values}
    nr.train(PROBLEM, list(grid_values), runs, common, per_value=per_value)
networks = nr.load_networks(problem, runs, "paper")
# reused networks keep the R-CLVF offset a of their training reference: the grid R-CLVF is solved again
# at that a when it differs, so that the comparison below is of one function
grid_values = nr.at_network_offset(problem, grid_values, networks, SOLVER)
print(f"R-CLVF offset a = {grid_values['rclvf'].meta['a']:.4g}")

# %% [markdown]
# ## 3. Each network against the grid
#
# Level 0 for the reach tubes and the avoid set; for the R-CLVF the `I_M` level of the grid (the
# largest sublevel set clear of the obstacle). *False safe* is the share of nodes the network
# calls good and the grid does not. A grid too coarse for the R-CLVF loses its SRCIS (quick mode):
# then there is no `I_M`, and so no RAS set.

# %%
metrics, im_empty = {}, None
for name, net in networks.items():
    try:
        metrics[name] = nr.compare(net, grid_values[name], problem).summary()
        nr.verification_figure(net, grid_values[name], problem).savefig(FIGURES / f"dubins_{name}.png", dpi=110)
    except nr.EmptyIMError as err:
        im_empty = err
        metrics[name] = nr.compare(net, grid_values[name], problem, level=0.0).summary()
        nr.verification_figure(net, grid_values[name], problem, level=0.0).savefig(FIGURES / f"dubins_{name}.png",
                                                                                   dpi=110)
print(json.dumps(metrics, indent=1))

# %% [markdown]
# ## 4. RAS sets: neural ACSs certified by the grid, against the grid-only set
#
# The grid's `I_M` finishes the states, so a network R-CLVF without an `I_M` of its own still drives them
# there (`nr.certify`, as `neural-ras-ras source=neural`).

# %%
if im_empty is not None:
    print(f"{im_empty}; no I_M on this grid, so Algorithm 1 certifies nothing: refine the grid")
else:
    settings = nr.PropagationSettings(mode="paper", stabilize_budget=10.0 if QUICK else 30.0)
    run = nr.certify(problem, networks, grid_values, candidates=CANDIDATE_SHAPE, settings=settings)
    print(json.dumps(run.extra["certification"], indent=1))
    nr.overlap_figure(problem, run).savefig(FIGURES / "dubins_ras.png", dpi=110)
print("figures in", FIGURES)
