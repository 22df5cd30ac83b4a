# neural-ras-ras: Algorithm 1 on a problem's candidate states from its value functions.
#   neural-ras-ras problem=paper_di1
#   neural-ras-ras problem=paper_di3 ras.sampling=value_optimal ras.disturbance=uniform robustness.seeds=5
#   neural-ras-ras problem=cart1d grid.shape=[81] grid_dir=/tmp/cart output_dir=/tmp/cart_ras
#   neural-ras-ras ... --cfg job                              # print the composed config, defaults included
#
# The sections' defaults live in Python, each written once (the schema: neural_ras/workflows/config_store.py):
#   ras            Algorithm 1 (neural_ras.propagation.settings.PropagationSettings): mode (robust: chained
#                  values, held-step margins and the falsification gate, so an accepted state's controller
#                  completes the task under every disturbance signal; paper: Algorithm 1 as written; sound:
#                  robust mode's values proven instead, a table controller, exit 1 when nothing is proven;
#                  auto: robust for a problem with a disturbance input, paper otherwise; neural_ras.propagation.modes),
#                  draws (control signals per candidate, accepted when any succeeds), delta (the
#                  sample-and-hold step; null: problem.frame_dt, robust mode frame_dt / k with at most 2 grid
#                  cells of motion per step), substeps (RK4 sub-steps per held step, obstacles checked at each),
#                  sampling (auto: uniform in paper mode, value_optimal in robust mode | uniform | center |
#                  value_optimal), disturbance (worst_case: the active value's, the paper's | uniform |
#                  bang_bang | zero), stabilize_budget (seconds of the stabilize-avoid block, paper mode), seed,
#                  disturbance_seed, im_refine (I_M's level on the grid refined this many times), dtype, device,
#                  batch_rows (the most rows a step handles at once, in blocks: no result depends on it)
#   ras.acs        the admissible control sets (neural_ras.acs.settings.ACSSettings): band_lower / band_upper
#                  (banded values: no constraint below -band_lower * w, empty above band_upper * w, w = the
#                  most V changes in a step), halfspace (level: V + delta dV/ds <= -level_margin | paper:
#                  dV/ds <= 0), level_margin, sample_margin (uniform / center sample from the ACS tightened by
#                  sample_margin * w), closed_tol, strict_margin, vertex_tol, held_step_margins (robust mode:
#                  tighten each grid half-space by its held-step margin)
#   gate           robust mode's falsification gate (neural_ras.certification.gate.GateSettings): every accepted
#                  state re-run under the adversaries (null: each windowed value's worst case, bang-bang and
#                  uniform signals per RK4 sub-step, the gradient adversary, every constant box corner), then
#                  a scenario bound over scenario_runs random (state, signal) pairs of scenario_policy:
#                  failure probability <= epsilon with confidence 1 - beta (14000 pairs, none failing:
#                  epsilon 9.9e-4 at beta 1e-6), seed
#   certification  source=neural (neural_ras.certification.settings.CertificationSettings): each grid check
#                  allows cells * sum_d |dV/dx_d| h_d + abs_tol; im_refine of the grid I_M; finish (grid: a
#                  state finishes when the grid R-CLVF places it in the grid's I_M | neural: when the network's
#                  R-CLVF is below its own level, and the grid removes those outside its I_M)
#   neural         source=neural: how the networks are driven (neural_ras.certification.settings.NeuralRunSettings);
#                  neither decides membership, so both are sound for any value: the sampling buffer
#                  (ras.acs.band_lower and sample_margin raised to margin_factor * max |V_net - V_grid| / w_net on
#                  the nodes with |V_grid| < margin_band; null: ras.acs.* as given) and stabilize_rate (the
#                  neural stabilize ACS demands dV/ds < -rate * hat_gamma * V: a rate < 1 absorbs the network's
#                  gradient error; acceptance needs the grid's I_M and every check on the way)
#   proof          ras.mode=sound (neural_ras.certification.proof.settings.ProofSettings): control_levels (held
#                  controls per control dim the table picks from), float_margin (of every comparison, times
#                  1 + max |V|), refine (proof cells per grid cell along each dim: tighter bounds, refine^n the
#                  work), held_cells (the most grid cells a held step moves), im_refine (refine of I_M's proof),
#                  im_rounds (the most rounds of I_M's fixed point, a level per cell),
#                  split (each cell's states bounded in split slices along each dim the drift depends on),
#                  enclosure_steps (the sub-steps each held step's displacement box is enclosed over),
#                  multipliers (how many S-procedure multipliers in [0, 1] each cell's step is tried with),
#                  certificate (held: the proof's own held-step values; grid: robust mode's)
#   robustness     re-run the accepted states under random disturbances: seeds (0: skip) of each of policies
#   storage        how the grid values are kept in memory (neural_ras.grid.storage.ValueStorage): dtype
#                  (float64 | float32: node values rounded to single precision, an error of at most
#                  max |V| * 2^-24 that robust mode adds to each value's level margin and to I_M's level;
#                  refused above max_error), gradients (per_frame: computed from the node values when a frame
#                  is read, the frame_cache last ones kept | stored: every frame's, 1 + n times the memory),
#                  frame_cache, max_error, held_step_bytes (robust mode's pooled held-step frames kept for the
#                  gate's re-runs; the others are made again)
#   runtime        how the work runs (neural_ras.runtime.Runtime; no result depends on it): threads (null: one
#                  below 50000 candidates / grid nodes, else the cores other processes leave free, chosen once
#                  at start), compile (of any solve of a missing value: true | false | auto), cache_dir
#                  (null: TORCHINDUCTOR_CACHE_DIR, else ~/.cache/neural_ras/inductor) and memory_limit (bytes;
#                  null: the memory available at start; a run whose values, candidates, batch or gate would
#                  exceed it is refused before it starts, as is one of over 1e6 steps: neural_ras.budgets)
# Renamed: values -> source, ras.acs.held_step -> ras.acs.held_step_margins, threads -> runtime.threads,
# solver.compile -> runtime.compile, neural_margin.{factor,band} -> neural.margin_{factor,band},
# neural_stabilize_rate -> neural.stabilize_rate.
defaults:
  - ras_schema
  - problem: paper_di1
  - solver: default
  - grid_overrides@grid: none         # must match the grid the values were computed on
  - grid_overrides@candidates: none   # null entries keep problem.candidate_grid()
  - paths: default
  - hydra: default
  - override hydra/job_logging: console   # the log file opens once the checks pass
  - _self_

output_dir: ${paths.output_root}/ras/${file_name:${problem.name},problem.name}
# Where the value functions come from. `grid`: <grid_dir>/<name>.npz as written by neural-ras-grid,
# computed with `solver` (and saved there) when a file is missing. `neural`: the networks in
# <runs>/<name>/ (one neural-ras-train run per value name, as `neural-ras-train value=paper` or
# `value=robust` writes) drive Algorithm 1 and every state is cross-checked against those grid values
# (neural_ras.certification); report.json gains `certification`.
source: grid
grid_dir: ${paths.output_root}/grid/${file_name:${problem.name},problem.name}
runs: null                  # source=neural: the folder of training runs
checkpoint: best            # source=neural: best (falls back to last) | last
compare_grid: true          # source=neural: also run the grid-only Algorithm 1 (IoU against it)
plot: true

# Hydra's own settings; --help lists this tool's config groups only (neural_ras.configs.TOOL_GROUPS).
hydra:
  run:
    dir: .   # Hydra creates its run folder before any check; the tool makes output_dir itself once they pass
  help:
    app_name: neural-ras-ras
    header: |
      neural-ras-ras: Algorithm 1 on a problem's candidate states from its value functions.
        neural-ras-ras problem=paper_di1
        neural-ras-ras problem=paper_di3 ras.mode=paper
        neural-ras-ras problem=cart1d grid.shape=[81] grid_dir=/tmp/cart output_dir=/tmp/cart_ras
    footer: |
      Exit codes: 0 success, 2 bad input (one line on stderr naming the key or file), 3 an internal error.
      conf/ras.yaml documents every key; `--cfg job` prints the composed config; --hydra-help: Hydra's options.
    template: |
      ${hydra.help.header}
      == Config groups (group=option) ==
      ${tool_groups:ras}

      == Config (override any key: key=value) ==
      $CONFIG
      ${hydra.help.footer}
