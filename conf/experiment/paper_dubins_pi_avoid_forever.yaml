# @package _global_
# Dubins car with |u| <= pi, avoid the disc and the box forever; the grid value converges by 9 s, so the network
# learns the 10 s avoid value and is read at its horizon. One of the four networks of the neural RAS run of
# paper_dubins_pi.
defaults:
  - base/paper_dubins_pi
value: avoid_forever
value_settings:
  horizon: 10.0
sampler:
  curriculum_steps: 6000
trainer:
  max_steps: 10000
  val_check_interval: 5000
