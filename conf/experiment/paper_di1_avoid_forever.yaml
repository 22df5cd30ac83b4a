# @package _global_
# Double integrator problem 1, avoid the obstacle ||x - (0, 1)|| <= 0.5 forever (the grid converges by 1.4 s).
# Targets: IoU >= 0.995 within 5 minutes on CPU (5000 steps: IoU 0.996 in 148 CPU s, BENCHMARKS.md).
defaults:
  - override /problem: paper_di1
value: avoid_forever
runtime:
  threads: 1
value_settings:
  horizon: 3.0
model:
  first_omega_0: 10.0
sampler:
  curriculum_steps: 2000
optim:
  lr: 3.0e-4
  lr_final: 1.0e-6
trainer:
  max_steps: 5000
  val_check_interval: 2000
validation:
  grid_shape: [101, 101]
  accuracy: very_high
