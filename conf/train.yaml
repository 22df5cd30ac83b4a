# neural-ras-train: train SIREN value functions on their HJI-VI residuals.
#   neural-ras-train problem=paper_di1 value=reach_1
#   neural-ras-train experiment=paper_di1_reach_1 trainer=gpu
#   neural-ras-train problem=paper_di1 value=all          # every value Algorithm 1 needs
#   neural-ras-train problem=paper_di3 value=robust value_settings.chained_to=<grid_dir>   # robust mode's values
#   neural-ras-train ... ckpt_path=<run>/checkpoints/last.ckpt   # resume exactly
defaults:
  - problem: paper_di1
  - paths: default
  - hydra: default
  - model: siren
  - trainer: default
  - callbacks: default
  - logger: default
  - supervision: none        # rollouts: hinge on rollout upper bounds (reach tubes)
  - init: none               # coarse_grid: warm start from a coarse grid value
  - _self_
  - experiment: null

task_name: train
value: reach_1               # a value name of the problem, `all` (the paper's values) or `robust` (chain_i, finish, ...)
seed: 0
# torch intra-op CPU threads (null: torch's default). On small CPU machines 1 is often fastest.
threads: null
# One folder per run: resolved config.yaml, checkpoints/, logs, figures/ (value=all: one subfolder per value).
output_dir: ${paths.output_root}/train/${file_name:${problem.name},problem.name}/${file_name:${value},value}/${now:%Y-%m-%d_%H-%M-%S}
ckpt_path: null              # resume from this checkpoint (value must not be `all`)

value_settings:
  horizon: null              # training horizon of converged values (avoid_forever, rclvf); null for reach/avoid
  rclvf_offset: null         # a of h = ||x - p|| - a; null: the problem's, else the grid reference's
  divergence_cap: null       # R-CLVF cap (> max h): values learnt as min(V, cap)
  boundary: exact            # exact: V = l + (tau/T) NN;  soft: terminal loss (+ optional pretraining)
  one_sided: false           # true: NN through a softplus, so V <= r (reach) / V >= c, h (avoid, R-CLVF) always
  # Robust mode's chain_i and finish: their target comes from the value they are chained to, read from this folder
  # (<dependency>.npz of neural-ras-grid, or a <dependency>/ training run; null with value=robust: the runs
  # trained before them in the same output folder)
  chained_to: null
  chain_margin_cells: null   # the chained target's margin in cells of the value's variation (null: the grid solver's)
  control_reserve: null      # trained for 1 - control_reserve of the control box (null: the grid solver's default)
# Per-value overrides for value=all, e.g. {rclvf: {horizon: 20, divergence_cap: 4}}.
per_value: {}

sampler:
  batch_size: 4096
  curriculum_steps: 1000
  pretrain_steps: 0
  terminal_fraction: 0.0
  seed: ${seed}
  # Importance sampling (stateless: every batch is a function of (seed, rank, step) and the network):
  focus_lo: null             # a sub-box of the domain [focus_lo, focus_hi] ...
  focus_hi: null
  focus_fraction: 0.0        # ... holding this share of every batch
  band_fraction: 0.0         # share of every batch chosen near V = band_level ...
  band_pool: 4               # ... as the closest of band_pool x as many uniform candidates
  band_level: auto           # auto: 0, or an R-CLVF's smallest h over the forever obstacle (its I_M level where
                             #   V = h there); or a number
  band_tau: uniform          # band candidates' tau: uniform in [0, tau_max], or leading: in the curriculum's
  band_tau_width: 0.1        #   leading slab [tau_max - band_tau_width * T, tau_max]
  # linear: tau_max grows with the step over curriculum_steps; residual: paced by the network's RMS residual on
  # pace_levels slabs of [0, T] (pace_points probes each, a slab is learnt below pace_tolerance), the linear
  # schedule as its floor
  curriculum: linear
  pace_levels: 8
  pace_points: 64
  pace_tolerance: 0.05
optim:
  lr: 1.0e-4
  lr_final: 1.0e-5
  weight_decay: 0.0
  warmup_steps: 0            # linear warm-up to lr, then cosine decay to lr_final at trainer.max_steps
loss:
  norm: l2
  terminal_weight: 1.0
  residual_power: 0.0        # > 0 weights each residual by (|r| / mean |r|)^power (toward the large ones)
train_step:
  # dV/dx and dV/dtau for the residual: reverse (closed-form vector-Jacobian chain through the sine layers),
  # forward (tangents carried up; costs n + 1 streams) or autograd (double backward, the reference)
  derivatives: reverse
  compile: false             # torch.compile the residual and its derivatives (pays back only in long runs)

validation:
  reference: solve           # none | solve (grid solve_value on `grid_shape`) | file (a GridValueFunction npz)
  path: null                 # reference=file: an npz, or a folder holding <value>.npz (value=all / robust)
  grid_shape: null           # validation grid (null: the problem's grid)
  accuracy: medium           # grid solver preset for reference=solve
  slices: 5                  # value-time slices for time-dependent values
  band: 0.1                  # |V_grid - level| < band for max_error_band
  level: auto                # auto: 0 (reach/avoid), I_M level for rclvf; or a number
  monitor: val/iou           # best checkpoint by this (train/loss without a reference)
  monitor_mode: max

plot: true
