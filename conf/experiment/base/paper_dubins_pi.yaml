# @package _global_
# What the four networks of paper_dubins_pi's neural RAS run share (reach_1, reach_2, avoid_forever, rclvf; each
# experiment/paper_dubins_pi_<value>.yaml starts from this and sets its own value, horizon, curriculum and steps):
# the Dubins car with |u| <= pi, one CPU thread, a 3 x 128 SIREN on (x, y, sin theta, cos theta, tau), batches of
# 8192, Adam at 3e-4 decaying to 1e-6, validated against a 57 x 57 x 26 grid solved with the high preset.
defaults:
  - override /problem: paper_dubins_pi
runtime:
  threads: 1
model:
  width: 128
  first_omega_0: 10.0
  output_scale: 4.0
sampler:
  batch_size: 8192
optim:
  lr: 3.0e-4
  lr_final: 1.0e-6
validation:
  grid_shape: [57, 57, 26]
  accuracy: high
