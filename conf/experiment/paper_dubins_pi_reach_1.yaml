# @package _global_
# Dubins car with |u| <= pi, reach tube of target 1 (planar disc at (0, 3)) over its 5 s window; heading encoded
# (sin, cos). One of the four networks of the neural RAS run of paper_dubins_pi (scripts/bench_neural_ras.py).
# Half of every batch is drawn near the network's zero level (sampler.band_fraction): the front keeps up with the
# grid's far better, at about 1.26x the CPU of a uniform step (worst slice IoU 0.801 / 0.817 with seeds 0 / 1
# against 0.726 with uniform batches, false-safe 0; BENCHMARKS.md, "Dubins reach tube: options alone").
defaults:
  - base/paper_dubins_pi
value: reach_1
sampler:
  band_fraction: 0.5
  curriculum_steps: 6000
trainer:
  max_steps: 10000
  val_check_interval: 5000
validation:
  slices: 3
