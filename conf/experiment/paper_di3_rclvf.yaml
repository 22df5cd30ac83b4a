# @package _global_
# Double integrator problem 3 (|d| <= 0.2, so a > 0 and a SRCIS), R-CLVF (gamma 0.2) trained time-dependent on
# tau in [0, 20] and read at tau = 20. Target: IoU >= 0.97 of {V <= I_M level} (the largest level whose sublevel
# set misses the forever obstacle). The offset a comes from the grid reference (rclvf_offset null).
# One-sided (V = h + (tau/T) softplus(NN) >= h, as the VI demands). A quarter of every batch is drawn in
# [-0.7, 0.7]^2 around the POI (I_M lies in |x1| <= 0.42, |x2| <= 0.5) and half is chosen near the I_M level
# (band_level auto: 0.5 - a, where the set touches the obstacle). IoU 0.980 (seed 0) against the 401^2 grid;
# the two-sided network of the same sampling gives 0.946, uniform batches 0.920 (BENCHMARKS.md, "R-CLVF
# networks: sampling and own I_M").
defaults:
  - override /problem: paper_di3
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
  focus_lo: [-0.7, -0.7]
  focus_hi: [0.7, 0.7]
  focus_fraction: 0.25
  band_fraction: 0.5
optim:
  lr: 3.0e-4
  lr_final: 1.0e-6
trainer:
  max_steps: 12000
  val_check_interval: 2000
validation:
  grid_shape: [61, 61]        # the grid R-CLVF of problem 3 converges slowly (minutes at 101^2)
  accuracy: very_high
