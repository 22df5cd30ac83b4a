# @package _global_
# Double integrator problem 1, reach tube of target 1 (||x|| <= 0.5) over 1 s.
# Targets: IoU >= 0.995, false-safe <= 0.1 %, max error <= 0.01 on |V| < 0.1 within 5 minutes on CPU.
defaults:
  - override /problem: paper_di1
value: reach_1
threads: 1
model:
  width: 64
  depth: 3
  first_omega_0: 10.0
sampler:
  batch_size: 4096
  curriculum_steps: 2000
optim:
  lr: 3.0e-4
  lr_final: 1.0e-6
trainer:
  max_steps: 12000
  val_check_interval: 2000
validation:
  grid_shape: [101, 101]
  accuracy: very_high
  slices: 5
