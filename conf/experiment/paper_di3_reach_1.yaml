# @package _global_
# Double integrator problem 3 (|d| <= 0.2 on x1'), reach tube of target 1 (||x|| <= 0.5) over 1 s.
# The settings of paper_di2_reach_1.yaml; the disturbance enters the Hamiltonian (worst case against the controller).
defaults:
  - override /problem: paper_di3
value: reach_1
runtime:
  threads: 1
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
