# @package _global_
# Double integrator problem 1, reach tube of target 1 (||x|| <= 0.5) over 1 s.
# Targets: IoU >= 0.995, false-safe <= 0.1 %, max error <= 0.01 on |V| < 0.1 within 5 minutes on 2 CPU cores.
# Half of every batch is chosen near the zero level (the closest of 4x as many uniform candidates under the
# current network); batches of 1024, which learn more per CPU second than 4096 (BENCHMARKS.md, "DI reach tube:
# batch size"); one thread, which a busy 2-core machine does not stall (BENCHMARKS.md, "DI reach tube speed,
# re-measured").
defaults:
  - override /problem: paper_di1
value: reach_1
runtime:
  threads: 1
model:
  first_omega_0: 10.0
sampler:
  batch_size: 1024
  curriculum_steps: 3000
  band_fraction: 0.5
  band_level: 0.0
optim:
  lr: 3.0e-4
  lr_final: 1.0e-6
trainer:
  max_steps: 18000
  val_check_interval: 3000
validation:
  grid_shape: [101, 101]
  accuracy: very_high
