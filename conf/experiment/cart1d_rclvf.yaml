# @package _global_
# 1D cart R-CLVF (gamma 0.5), the paper's Fig. 1 example. Target: max error < 5e-3 against the closed form
# on |x| <= 0.9 within 2 minutes on 2 CPU cores.  neural-ras-train experiment=cart1d_rclvf
defaults:
  - override /problem: cart1d
value: rclvf
threads: 1
value_settings:
  horizon: 2.0               # converged on |x| <= 0.955 (s* = ln(gamma / ((1 + gamma)(1 - |x|))))
  rclvf_offset: 0.0          # p = 0 is stabilizable: a = 0
  divergence_cap: 2.2        # > max h = 2 on [-2, 2]
model:
  width: 64
  depth: 3
  first_omega_0: 10.0
sampler:
  batch_size: 1024
  curriculum_steps: 1500
optim:
  lr: 3.0e-4
  lr_final: 1.0e-6
trainer:
  max_steps: 12000
  val_check_interval: 2000
validation:
  grid_shape: [401]
  accuracy: very_high
  slices: 1
