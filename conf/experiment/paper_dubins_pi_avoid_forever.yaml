# @package _global_
# Dubins car with |u| <= pi, avoid the disc and the box forever; the grid value converges by 9 s, so the network
# learns the 10 s avoid value and is read at its horizon. One of the four networks of the neural RAS run of
# paper_dubins_pi.
defaults:
  - override /problem: paper_dubins_pi
value: avoid_forever
threads: 1
value_settings:
  horizon: 10.0
model:
  width: 128
  depth: 3
  first_omega_0: 10.0
  output_scale: 4.0
sampler:
  batch_size: 8192
  curriculum_steps: 6000
optim:
  lr: 3.0e-4
  lr_final: 1.0e-6
trainer:
  max_steps: 10000
  val_check_interval: 5000
validation:
  grid_shape: [57, 57, 26]
  accuracy: high
