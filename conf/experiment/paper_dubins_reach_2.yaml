# @package _global_
# Dubins car, reach tube of target 2 (planar disc at (3.5, 3.5)) over its 8 s window; heading encoded (sin, cos).
# Target: IoU >= 0.97, false-safe <= 1 %. Measured on one CPU thread (BENCHMARKS.md): these settings, 30000 steps in
# 2414 CPU s, IoU 0.81 / false-safe 0.18 % (8000 steps with a 3000-step curriculum: 0.74 / 0.20 %); the network's set
# lags the grid's (conservative, false-unsafe 4 %), so the target needs more steps at the full horizon (a GPU).
defaults:
  - override /problem: paper_dubins
value: reach_2
runtime:
  threads: 1
model:
  width: 128
  first_omega_0: 10.0
  output_scale: 4.0
sampler:
  batch_size: 8192
  curriculum_steps: 20000
optim:
  lr: 3.0e-4
  lr_final: 1.0e-6
trainer:
  max_steps: 30000
  val_check_interval: 5000
validation:
  grid_shape: [57, 57, 26]
  accuracy: high
  slices: 3
