# @package _global_
# Dubins car, reach tube of target 2 (planar disc at (3.5, 3.5)) over its 8 s window; heading encoded (sin, cos).
# Target: IoU >= 0.97, false-safe <= 1 % (GPU-sized; the CPU run reports what it reaches in its budget).
defaults:
  - override /problem: paper_dubins
value: reach_2
threads: 1
model:
  width: 128
  depth: 3
  first_omega_0: 10.0
  output_scale: 4.0
sampler:
  batch_size: 8192
  curriculum_steps: 3000
optim:
  lr: 3.0e-4
  lr_final: 1.0e-6
trainer:
  max_steps: 8000
  val_check_interval: 2000
validation:
  grid_shape: [57, 57, 26]
  accuracy: high
  slices: 3
