# @package _global_
# Double integrator problem 1, R-CLVF (gamma 0.2) trained time-dependent on tau in [0, 20] (the grid converges
# by ~20 s) and read at tau = 20. Target: IoU >= 0.97 of {V <= I_M level} (the largest level whose sublevel
# set misses the forever obstacle). The offset a comes from the grid reference (rclvf_offset null).
# One-sided (V = h + (tau/T) softplus(NN) >= h): IoU 0.980 and own I_M IoU 0.990 against the 401^2 grid, where
# the two-sided network gives 0.975 and 0.961 (BENCHMARKS.md, "R-CLVF networks: sampling and own I_M").
defaults:
  - override /problem: paper_di1
value: rclvf
runtime:
  threads: 1
value_settings:
  horizon: 20.0
  divergence_cap: 10.0
  one_sided: true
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
