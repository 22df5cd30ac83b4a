# @package _global_
# Dubins car with |u| <= pi, reach tube of target 2 (planar disc at (3.5, 3.5)) over its 8 s window; heading
# encoded (sin, cos). One of the four networks of the neural RAS run of paper_dubins_pi.
defaults:
  - override /problem: paper_dubins_pi
value: reach_2
threads: 1
model:
  width: 128
  depth: 3
  first_omega_0: 10.0
  output_scale: 4.0
sampler:
  batch_size: 8192
  curriculum_steps: 8000
optim:
  lr: 3.0e-4
  lr_final: 1.0e-6
trainer:
  max_steps: 12000
  val_check_interval: 6000
validation:
  grid_shape: [57, 57, 26]
  accuracy: high
  slices: 3
