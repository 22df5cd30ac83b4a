# @package _global_
# Dubins car with |u| <= pi, R-CLVF of the POI (3.5, 3.5, any heading) on the planar distance, a = 1.2 (the
# problem's), gamma 0.2, trained time-dependent on tau in [0, 20] (the grid converges by 18 s) and read at
# tau = 20; values capped at 15 (the cap must exceed max h = 12.2 over the domain; the I_M level is 0.38).
# The validation reference is the problem's 113 x 113 x 51 grid: on coarser grids the scheme's dissipation
# erodes the SRCIS and no I_M exists. Solving it takes about 12 CPU minutes;
# validation.reference=file validation.path=<neural-ras-grid output>/rclvf.npz reuses a solved one.
# One-sided (V = h + (tau/T) softplus(NN) >= h, as the VI demands), so the network has an I_M of its own: its
# values on the obstacle box are at least h there (>= 0.38). A quarter of every batch is drawn in the box
# [0.5, 6.5]^2 around the POI, where the stabilize phase runs, and half near the I_M level (band_level auto:
# h at the box corner). Learning rate 1e-3 (3e-4 left the values in the I_M band 0.36 too high after 16000
# steps): own I_M level 0.416, IoU 0.846 with the grid's I_M; at the grid's level 0.838 (3e-4: 0.800 and
# 0.568). The two-sided network of the same budget had no I_M (its SRCIS reached into the box) and IoU 0.645
# at the grid's level (BENCHMARKS.md, "R-CLVF networks: sampling and own I_M").
defaults:
  - base/paper_dubins_pi
value: rclvf
value_settings:
  horizon: 20.0
  divergence_cap: 15.0
  one_sided: true
model:
  output_scale: 5.0
sampler:
  curriculum_steps: 8000
  focus_lo: [0.5, 0.5, -3.141592653589793]
  focus_hi: [6.5, 6.5, 3.141592653589793]
  focus_fraction: 0.25
  band_fraction: 0.5
optim:
  lr: 1.0e-3
trainer:
  max_steps: 16000
  val_check_interval: 8000
validation:
  grid_shape: null
  accuracy: very_high
