# @package _global_
# Double integrator problem 3 (|d| <= 0.2 on x1'), avoid the obstacle ||x - (0, 1)|| <= 0.5 forever (the grid converges by 1.4 s).
# The settings of paper_di2_avoid_forever.yaml; the disturbance enters the Hamiltonian (worst case against the controller).
defaults:
  - override /problem: paper_di3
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
  max_steps: 12000
  val_check_interval: 2000
validation:
  grid_shape: [101, 101]
  accuracy: very_high
