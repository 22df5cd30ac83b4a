# @package _global_
# 1D cart R-CLVF (gamma 0.5), the paper's Fig. 1 example. Target: max error < 5e-3 against the closed form
# on |x| <= 0.9 within 2 minutes on 2 CPU cores.  neural-ras-train experiment=cart1d_rclvf
# What gets there (BENCHMARKS.md, "Neural training"): 3/4 of every batch in |x| <= 0.95, where the R-CLVF is
# finite and measured (outside it runs into the divergence cap along a moving front that otherwise dominates
# the loss), and an L1 residual loss, which drives the residual to exactly 0 where V = h (|x| <= 2/3) instead
# of spreading a +-5e-3 ripple over the interval as the mean-square loss does.
defaults:
  - override /problem: cart1d
value: rclvf
runtime:
  threads: 1
value_settings:
  horizon: 2.0               # converged on |x| <= 0.955 (s* = ln(gamma / ((1 + gamma)(1 - |x|))))
  rclvf_offset: 0.0          # p = 0 is stabilizable: a = 0
  divergence_cap: 2.2        # > max h = 2 on [-2, 2]
model:
  first_omega_0: 10.0
sampler:
  batch_size: 1024
  curriculum_steps: 1500
  focus_lo: [-0.95]
  focus_hi: [0.95]
  focus_fraction: 0.75
optim:
  lr: 3.0e-4
  lr_final: 1.0e-6
loss:
  norm: l1
trainer:
  max_steps: 9000
  val_check_interval: 2000
validation:
  grid_shape: [401]
  accuracy: very_high
  slices: 1
