# neural-ras-verify RUN_DIR [key=value ...]: a trained value network against its grid ground truth.
#   neural-ras-verify outputs/train/paper_di1/reach_1/<date>                    # solve on the run's problem grid
#   neural-ras-verify RUN_DIR grid_shape=[101,101] accuracy=medium              # a coarser, faster reference
#   neural-ras-verify RUN_DIR grid_values=outputs/grid/paper_di1/reach_1.npz    # reuse neural-ras-grid's file
#   neural-ras-verify RUN_DIR gates.max_false_safe=0.001 gates.min_iou=0.99     # exit 1 when a gate fails
# Exit codes: 0 every gate passed, 1 a gate failed, 2 bad input (missing / truncated / mismatched
# config, checkpoint or grid file, or a bad option). Overrides use the key=value syntax of the other tools.
checkpoint: best            # best (falls back to last) | last
output_dir: null            # null: <RUN_DIR>/verify
grid_values: null           # npz of the same value written by neural-ras-grid; null: solve it
grid_shape: null            # solve on this grid (e.g. [101,101]); null: the run's problem grid
accuracy: high              # solver preset of the solve: low | medium | high | very_high
slices: 5                   # value-time slices -T .. 0 of finite-horizon values (>= 2)
band: 0.1                   # max error is taken where |V_grid - level| < band
level: auto                 # auto: 0 (reach/avoid), the grid's I_M level (rclvf); or a number
plot: true                  # figures/<value>.png: level sets overlaid, error maps (3-D: x3 slices)
# Gates on the worst slice; null = not checked.
gates:
  max_false_safe: null      # share of nodes the network calls good and the grid does not
  max_false_unsafe: null
  min_iou: null
  min_sign_agreement: null
  max_error: null           # max |V - V_grid| where |V_grid - level| < band
  max_mse: null
