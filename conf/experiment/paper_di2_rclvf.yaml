# @package _global_
# Double integrator problem 2, R-CLVF (gamma 0.2) trained time-dependent on tau in [0, 20] and read at tau = 20.
# The settings of paper_di1_rclvf.yaml (DI2 shares DI1's target 1, obstacle, gamma and poi).
defaults:
  - override /problem: paper_di2
value: rclvf
runtime:
  threads: 1
value_settings:
  horizon: 20.0
  divergence_cap: 10.0
  rclvf_offset: 0.01          # the 401^2 grid R-CLVF's a, which certifies the network's RAS runs (a 101^2 reference gives 0.12)
model:
  first_omega_0: 10.0
  output_scale: 5.0
sampler:
  curriculum_steps: 4000
optim:
  lr: 3.0e-4
  lr_final: 1.0e-6
trainer:
  max_steps: 12000
  val_check_interval: 2000
validation:
  grid_shape: [101, 101]
  accuracy: very_high
