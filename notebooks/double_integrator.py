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
# that `neural-ras-grid problem=paper_di1 value_set=paper grid.shape=[201,201] output_dir=<folder>` wrote
# (their fingerprints are checked: a file solved from other inputs is refused).
# Run it as a script (`python notebooks/double_integrator.py`) or open it with jupytext.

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
PROBLEM = "paper_di1"
GRID_SHAPE = [41, 41] if QUICK else [201, 201]
CANDIDATE_SHAPE = (21, 21) if QUICK else (101, 101)
SOLVER = nr.SolverSettings(accuracy="medium" if QUICK else "high")
HERE = Path(__file__).resolve().parent if "__file__" in globals() else Path.cwd()
FIGURES = Path(os.environ.get("NEURAL_RAS_FIGURES") or (tempfile.mkdtemp() if QUICK else HERE / "figures"))
FIGURES.mkdir(parents=True, exist_ok=True)
torch.set_num_threads(2)

# %% [markdown]
# ## 1. Grid values (ground truth)
#
# `nr.solve` gives the values paper mode reads; with a folder it reads the files there that were solved
# from this problem and these settings (their fingerprint) and solves the others into it.

# %%
grid_dir = Path(os.environ["NEURAL_RAS_GRID"]) if os.environ.get("NEURAL_RAS_GRID") else None
problem = nr.load_problem(PROBLEM, grid={"shape": GRID_SHAPE})
# files of neural-ras-grid were solved with its default settings; without them, SOLVER's
grid_values = nr.solve(problem, "paper", solver=None if grid_dir else SOLVER, folder=grid_dir)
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
    nr.train(PROBLEM, list(grid_values), runs, common, per_value={"rclvf": offset})
networks = nr.load_networks(problem, runs, "paper")
# reused networks keep the R-CLVF offset a of their training reference: the grid R-CLVF is solved again
# at that a when it differs, so that the comparison below is of one function
grid_values = nr.at_network_offset(problem, grid_values, networks, SOLVER)
print(f"R-CLVF offset a = {grid_values['rclvf'].meta['a']:.4g}")

# %% [markdown]
# ## 3. Each network against the grid
#
# Level 0 for the reach tube and the avoid set; for the R-CLVF the `I_M` level of the grid (the
# largest sublevel set clear of the obstacle). *False safe* is the share of nodes the network
# calls good and the grid does not.

# %%
metrics = {}
for name, net in networks.items():
    metrics[name] = nr.compare(net, grid_values[name], problem).summary()
    nr.verification_figure(net, grid_values[name], problem).savefig(FIGURES / f"di1_{name}.png", dpi=110)
print(json.dumps(metrics, indent=1))

# %% [markdown]
# ## 4. RAS sets: neural ACSs certified by the grid, against the grid-only set
#
# `nr.certify` runs what `neural-ras-ras source=neural` runs: the networks' ACSs drive Algorithm 1, the grid
# values check every state at every step (the sampling buffer and neural stabilize rate of
# `nr.NeuralRunSettings`), and the grid-only set on the same candidates gives the overlap.

# %%
settings = nr.PropagationSettings(mode="paper", stabilize_budget=10.0 if QUICK else 30.0)
run = nr.certify(problem, networks, grid_values, candidates=CANDIDATE_SHAPE, settings=settings)
print(json.dumps(run.extra["certification"], indent=1))
nr.overlap_figure(problem, run).savefig(FIGURES / "di1_ras.png", dpi=110)
print("figures in", FIGURES)
