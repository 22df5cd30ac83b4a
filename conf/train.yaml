# neural-ras-train: train SIREN value functions on their HJI-VI residuals.
#   neural-ras-train problem=paper_di1 value=reach_1
#   neural-ras-train experiment=paper_di1_reach_1 trainer=gpu
#   neural-ras-train problem=paper_di1 value=paper value_settings.horizon=20   # every value Algorithm 1 needs
#   neural-ras-train problem=paper_di3 value=robust value_settings.chained_to=<grid_dir> value_settings.horizon=20
#   neural-ras-train ... ckpt_path=<run>/checkpoints/last.ckpt   # resume exactly
#   neural-ras-train ... --cfg job                        # print the composed config, defaults included
#
# The sections model, value_settings, sampler, optim, loss, train_step, supervision, init and validation are
# settings dataclasses whose defaults live in Python, each written once (neural_ras/neural/options.py,
# sampler_options.py, reference_options.py; the schemas: neural_ras/workflows/config_store.py). This file and
# the experiments set only what differs; an unknown key or a value of the wrong type is refused.
#   model           width, depth, omega_0, first_omega_0, output_scale (conf/model/siren.yaml)
#   value_settings  horizon (converged values: avoid_forever, rclvf; null for reach/avoid; with value=paper or
#                   robust the converged values' horizon, the tubes keeping the problem's), rclvf_offset (a of
#                   h = ||x - p|| - a; null: the problem's, else the grid reference's), divergence_cap (the
#                   R-CLVF's cap, > max h), boundary (exact: V = l + (tau/T) NN; soft: a terminal loss),
#                   one_sided (V <= r for reach, V >= c, h otherwise, by construction); robust mode's chain_i
#                   and finish: chained_to (the folder holding the value each is chained to: <dependency>.npz
#                   of neural-ras-grid or a <dependency>/ run; null with value=robust: the runs trained before
#                   them in the same output folder), chain_margin_cells, control_reserve (null: the grid
#                   solver's)
#   sampler         batch_size, curriculum_steps, pretrain_steps, terminal_fraction, seed; importance sampling
#                   (every batch a function of (seed, rank, step) and the network): a focus box [focus_lo,
#                   focus_hi] holding focus_fraction of every batch; band_fraction chosen near V = band_level
#                   (auto: 0, or an R-CLVF's smallest h over the forever obstacle) as the closest of band_pool x
#                   as many candidates, their tau uniform or (band_tau=leading) in the curriculum's leading slab
#                   of width band_tau_width T; curriculum linear, or residual: paced by the network's RMS
#                   residual on pace_levels slabs (pace_points probes each, learnt below pace_tolerance)
#   optim           lr, lr_final, weight_decay, warmup_steps (linear warm-up, then cosine decay to lr_final)
#   loss            norm (l2 | l1), terminal_weight (soft boundary), residual_power (> 0 weights each residual
#                   by (|r| / mean |r|)^power)
#   train_step      derivatives: reverse (closed-form vector-Jacobian chain through the sine layers), forward
#                   (tangents carried up; n + 1 streams) or autograd (double backward, the reference); compile
#                   (torch.compile the residual; pays back only in long runs)
#   validation      the grid reference: reference (none | solve: solved on grid_shape at accuracy | file: the
#                   npz at path, or a folder holding <value>.npz), slices, band (max error where
#                   |V_grid - level| < band), level (auto: 0, the I_M level for rclvf; or a number); the best
#                   checkpoint's monitor (val/iou; train/loss without a reference) and monitor_mode
#   runtime         threads (torch intra-op threads; null: torch's default; on small CPU machines 1 is often
#                   fastest), compile and cache_dir (of any grid solve of a reference), memory_limit (bytes; null:
#                   the memory available at start; a batch whose estimate exceeds it is refused, as is a run of
#                   over 1e10 points, max_steps x batch_size: neural_ras.budgets), neural_ras.runtime.Runtime
defaults:
  - train_schema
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
  - override hydra/job_logging: console   # the log file opens once the checks pass

value: reach_1               # a value name of the problem, `paper` (the paper's values) or `robust` (chain_i, finish, ...)
seed: 0
# One folder per run: resolved config.yaml, checkpoints/, logs, figures/ (value=paper: one subfolder per value).
output_dir: ${paths.output_root}/train/${file_name:${problem.name},problem.name}/${file_name:${value},value}/${now:%Y-%m-%d_%H-%M-%S}
ckpt_path: null              # resume from this checkpoint (value must name one value)
# Per-value overrides of value_settings for value=paper / robust, e.g. {rclvf: {horizon: 20, divergence_cap: 4}}
# or +per_value.rclvf.horizon=20 (each key a value of the problem, each inner key a value_settings key).
per_value: {}

sampler:
  seed: ${seed}

plot: true

# Hydra's own settings; --help lists this tool's config groups only (neural_ras.configs.TOOL_GROUPS).
hydra:
  help:
    app_name: neural-ras-train
    header: |
      neural-ras-train: train SIREN value functions on their HJI-VI residuals.
        neural-ras-train problem=paper_di1 value=reach_1
        neural-ras-train experiment=paper_di1_reach_1
        neural-ras-train problem=paper_di1 value=paper value_settings.horizon=20
    footer: |
      Exit codes: 0 trained, 1 training diverged, 2 bad input (one line on stderr naming the key or file), 3 an internal error.
      conf/train.yaml documents every key; `--cfg job` prints the composed config; --hydra-help: Hydra's options.
    template: |
      ${hydra.help.header}
      == Config groups (group=option) ==
      ${tool_groups:train}

      == Config (override any key: key=value) ==
      $CONFIG
      ${hydra.help.footer}
