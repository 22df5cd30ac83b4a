# @package _global_
# Dubins car with |u| <= pi, reach tube of target 2 (planar disc at (3.5, 3.5)) over its 8 s window; heading
# encoded (sin, cos). One of the four networks of the neural RAS run of paper_dubins_pi.
# Half of every batch is drawn near the network's zero level (sampler.band_fraction): the front keeps up with the
# grid's far better, at about 1.26x the CPU of a uniform step (worst slice IoU 0.852 / 0.846 with seeds 0 / 1
# against 0.695 with uniform batches; false-safe 2.9 % / 0 at t = -8; BENCHMARKS.md, "Dubins reach tube:
# options alone").
defaults:
  - base/paper_dubins_pi
value: reach_2
sampler:
  band_fraction: 0.5
  curriculum_steps: 8000
trainer:
  max_steps: 12000
  val_check_interval: 6000
validation:
  slices: 3
