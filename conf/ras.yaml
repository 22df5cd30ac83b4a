# neural-ras-ras: Algorithm 1 on a problem's candidate states from its value functions.
#   neural-ras-ras problem=paper_di1
#   neural-ras-ras problem=paper_di3 ras.sampling=value_optimal ras.disturbance=uniform robustness.seeds=5
#   neural-ras-ras problem=cart1d grid.shape=[81] grid_dir=/tmp/cart output_dir=/tmp/cart_ras
defaults:
  - problem: paper_di1
  - paths: default
  - hydra: default
  - _self_

task_name: ras
output_dir: ${paths.output_root}/ras/${problem.name}
# Where the value functions come from. `grid`: <grid_dir>/<name>.npz as written by neural-ras-grid,
# computed with `solver` (and saved there) when a file is missing. `neural`: the networks in
# <runs>/<name>/ (one neural-ras-train run per value name, as `neural-ras-train value=all` writes)
# drive Algorithm 1 and every state is cross-checked against those grid values
# (neural_ras.certification); report.json gains `certification`.
values: grid
grid_dir: ${paths.output_root}/grid/${problem.name}
runs: null                  # values=neural: the folder of training runs
checkpoint: best            # values=neural: best (falls back to last) | last
compare_grid: true          # values=neural: also run the grid-only Algorithm 1 (IoU against it)
certification:              # values=neural: each grid check allows cells * sum_d |dV/dx_d| h_d + abs_tol
  cells: 1.0
  abs_tol: 1.0e-06
  im_refine: 2              # the grid I_M level from the problem grid refined this many times
  # When a state finishes (neural_ras.certification): grid = at the first stabilize step the grid
  # R-CLVF places it in the grid's I_M (the neural R-CLVF only drives the stabilize ACS; the library
  # default, better on DI problem 2, BENCHMARKS.md); neural = when the network's R-CLVF is below its
  # own I_M level, and the grid removes the finished states outside its I_M (GRID_STABILIZE). Both
  # are sound; the robustness re-runs re-run the same certified procedure
  # (neural_ras.certification.certified_robustness).
  finish: grid
# values=neural: the sampling buffer of the neural runs (neural_ras.neural_ras_run.NeuralMargin):
# ras.band_lower and ras.sample_margin are raised to K = factor * max |V_net - V_grid| / w_net on the
# nodes with |V_grid| < band, so sampling aims the networks' worst value error inside their level
# sets. It changes only which control is sampled (membership and every check stay), so it is sound
# for any factor; factor: null keeps ras.* as given. The grid-only comparison run keeps ras.*.
neural_margin:
  factor: 1.0
  band: 0.1                 # the neural-ras-verify band (max_error_band)
# values=neural: the neural stabilize ACS demands dV/ds < -rate * hat_gamma * V of the network's R-CLVF
# (neural_ras.neural_ras_run.neural_problem): a rate < 1 absorbs the network's gradient error (DI
# problem 2 needs <= 0.8, the benchmarks use 0.5). Sound for any rate >= 0: acceptance needs the grid's
# I_M and every check on the way. null = 1 (the problem's hat_gamma).
neural_stabilize_rate: 0.5
# Overrides of the problem's grid (must match the grid the values were computed on; null keeps it).
grid:
  lo: null
  hi: null
  shape: null
# Overrides of the candidate grid (null entries keep problem.candidate_grid()).
candidates:
  lo: null
  hi: null
  shape: null
solver:
  accuracy: very_high
  scheme: null
  rk_order: null
  dissipation: global
  cfl: 0.75
  dtype: float64
  device: cpu
  compile: auto
# Algorithm 1 (neural_ras.propagation.PropagationSettings + neural_ras.acs.ACSSettings).
ras:
  delta: null               # sample-and-hold step [s]; null = problem.frame_dt
  substeps: 2               # RK4 sub-steps per held step (obstacles are checked at each)
  sampling: uniform         # uniform (the paper) | center | value_optimal
  disturbance: worst_case   # worst_case (active value, the paper) | uniform | bang_bang | zero
  stabilize_budget: 30.0    # seconds allowed in the stabilize-avoid block
  seed: 0
  disturbance_seed: null
  im_refine: 2              # I_M level from the problem grid refined this many times
  dtype: float64
  device: cpu
  num_threads: null         # torch CPU threads during the loop (null: torch's default)
  band_lower: 1.0           # banded values: no constraint below -band_lower * w (w = max |dV| per step)
  band_upper: 0.1           # ... empty above band_upper * w
  halfspace: level          # level (V + delta dV/ds <= -level_margin) | paper (dV/ds <= 0)
  level_margin: 1.0e-06
  sample_margin: 0.5        # uniform/center sample from the ACS tightened by sample_margin * w
  closed_tol: 1.0e-09
  strict_margin: 1.0e-09
  vertex_tol: 1.0e-10
# Re-simulate the accepted states under random disturbances (0 seeds = skip).
robustness:
  seeds: 0
  policies: [uniform, bang_bang]
plot: true
