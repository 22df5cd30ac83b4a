# neural-ras-ras: Algorithm 1 on a problem's candidate states from its value functions.
#   neural-ras-ras problem=paper_di1
#   neural-ras-ras problem=paper_di3 ras.sampling=value_optimal ras.disturbance=uniform robustness.seeds=5
#   neural-ras-ras problem=cart1d grid.shape=[81] grid_dir=/tmp/cart output_dir=/tmp/cart_ras
defaults:
  - problem: paper_di1
  - solver: default
  - grid_overrides@grid: none         # must match the grid the values were computed on
  - grid_overrides@candidates: none   # null entries keep problem.candidate_grid()
  - paths: default
  - hydra: default
  - _self_

task_name: ras
output_dir: ${paths.output_root}/ras/${file_name:${problem.name},problem.name}
# Where the value functions come from. `grid`: <grid_dir>/<name>.npz as written by neural-ras-grid,
# computed with `solver` (and saved there) when a file is missing. `neural`: the networks in
# <runs>/<name>/ (one neural-ras-train run per value name, as `neural-ras-train value=all` writes)
# drive Algorithm 1 and every state is cross-checked against those grid values
# (neural_ras.certification); report.json gains `certification`.
values: grid
grid_dir: ${paths.output_root}/grid/${file_name:${problem.name},problem.name}
runs: null                  # values=neural: the folder of training runs
checkpoint: best            # values=neural: best (falls back to last) | last
compare_grid: true          # values=neural: also run the grid-only Algorithm 1 (IoU against it)
certification:              # values=neural: each grid check allows cells * sum_d |dV/dx_d| h_d + abs_tol
  _target_: neural_ras.certification.settings.CertificationSettings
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
# values=neural: the sampling buffer of the neural runs (neural_ras.certification.neural_runs.NeuralMargin):
# ras.acs.band_lower and ras.acs.sample_margin are raised to K = factor * max |V_net - V_grid| / w_net on the
# nodes with |V_grid| < band, so sampling aims the networks' worst value error inside their level
# sets. It changes only which control is sampled (membership and every check stay), so it is sound
# for any factor; factor: null keeps ras.acs.* as given. The grid-only comparison run keeps ras.acs.*.
neural_margin:
  factor: 1.0
  band: 0.1                 # the neural-ras-verify band (max_error_band)
# values=neural: the neural stabilize ACS demands dV/ds < -rate * hat_gamma * V of the network's R-CLVF
# (neural_ras.certification.neural_runs.neural_problem): a rate < 1 absorbs the network's gradient
# error (BENCHMARKS.md, "Neural RAS sets"). Sound for any rate >= 0: acceptance needs the grid's
# I_M and every check on the way. null = 1 (the problem's hat_gamma).
neural_stabilize_rate: 0.5
# Algorithm 1 (neural_ras.propagation.settings.PropagationSettings, its acs: neural_ras.acs.settings.ACSSettings).
ras:
  _target_: neural_ras.propagation.settings.PropagationSettings
  # robust: chained values, held-step margins and the falsification gate, so an accepted state's
  # controller completes the task under every disturbance signal; paper: Algorithm 1 as written; auto:
  # robust for a problem with a disturbance input, paper otherwise (neural_ras.propagation.stepper).
  mode: auto
  draws: 1                  # control signals drawn per candidate (accepted when any succeeds)
  delta: null               # sample-and-hold step [s]; null = problem.frame_dt (robust mode: frame_dt / k,
                            # the smallest k with at most 2 grid cells of motion per step)
  substeps: 2               # RK4 sub-steps per held step (obstacles are checked at each)
  sampling: auto            # auto (paper: uniform; robust: value_optimal) | uniform | center | value_optimal
  disturbance: worst_case   # worst_case (active value, the paper) | uniform | bang_bang | zero
  stabilize_budget: 30.0    # seconds allowed in the stabilize-avoid block
  seed: 0
  disturbance_seed: null
  im_refine: 2              # I_M level from the problem grid refined this many times
  dtype: float64
  device: cpu
  acs:                      # the admissible control sets (neural_ras.acs.settings.ACSSettings)
    _target_: neural_ras.acs.settings.ACSSettings
    band_lower: 1.0         # banded values: no constraint below -band_lower * w (w = max |dV| per step)
    band_upper: 0.1         # ... empty above band_upper * w
    halfspace: level        # level (V + delta dV/ds <= -level_margin) | paper (dV/ds <= 0)
    level_margin: 1.0e-06
    sample_margin: 0.5      # uniform/center sample from the ACS tightened by sample_margin * w
    closed_tol: 1.0e-09
    strict_margin: 1.0e-09
    vertex_tol: 1.0e-10
    held_step: true         # robust mode: tighten each grid half-space by its held-step margin
# Robust mode's falsification gate (neural_ras.certification.gate): every accepted state re-run under
# the adversary suite (null: each windowed value's worst case, bang-bang / uniform signals per RK4
# sub-step, the gradient adversary, every constant box corner), then a scenario bound over
# scenario_runs random (state, signal) pairs of the gated set, run in the same batch: failure probability
# <= epsilon with confidence 1 - beta (14000 pairs, none failing: epsilon 9.9e-4 at beta 1e-6).
gate:
  _target_: neural_ras.certification.gate.GateSettings
  adversaries: null
  scenario_runs: 14000
  scenario_policy: bang_bang_substep
  beta: 1.0e-06
  seed: 0
# Re-simulate the accepted states under random disturbances (0 seeds = skip).
robustness:
  seeds: 0
  policies: [uniform, bang_bang]
plot: true
# How the work runs on this machine (neural_ras.runtime.Runtime; no result depends on it): torch intra-op
# threads (null: one below 50000 grid nodes / candidates, else the cores other processes leave free, chosen
# once at start), the compile policy of the grid stages and gradient packers (true | false | auto: compile
# where the modelled time saved beats the compile) and the compile cache (null: TORCHINDUCTOR_CACHE_DIR, else
# ~/.cache/neural_ras/inductor, so a second run on this machine starts warm).
runtime:
  threads: null
  compile: auto
  cache_dir: null
