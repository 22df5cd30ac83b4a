# neural-ras-verify RUN_DIR [key=value ...]: a trained value network against its grid ground truth.
#   neural-ras-verify outputs/train/paper_di1/reach_1/<date>                      # solve on the run's problem grid
#   neural-ras-verify RUN_DIR grid_shape=[101,101] accuracy=medium                # a coarser, faster reference
#   neural-ras-verify RUN_DIR reference=file path=outputs/grid/paper_di1/reach_1.npz   # reuse neural-ras-grid's file
#   neural-ras-verify RUN_DIR gates.max_false_safe=0.001 gates.min_iou=0.99       # exit 1 when a gate fails
# Exit codes: 0 every gate passed, 1 a gate failed, 2 bad input (missing / truncated / mismatched
# config, checkpoint or grid file, or a bad option). Overrides use the key=value syntax of the other tools.
#
# The options and their defaults live in Python: neural_ras.workflows.verify.VerifySettings, whose reference
# settings are neural_ras.neural.reference_options.ReferenceSettings (neural-ras-train's validation.* keys):
#   reference     solve (the grid value solved on grid_shape with accuracy) | file (read from path)
#   path          reference=file: an npz of the same value written by neural-ras-grid, or the folder holding it
#   grid_shape    the grid of a solve (e.g. [101,101]); null: the run's problem grid
#   accuracy      solver preset of a solve: low | medium | high (verify's default) | very_high
#   slices        value-time slices -T .. 0 of finite-horizon values (>= 2)
#   band          the max error is taken where |V_grid - level| < band
#   level         auto: 0 (reach/avoid), the grid's I_M level (rclvf); or a number
#   checkpoint    best (falls back to last) | last
#   output_dir    null: <RUN_DIR>/verify
#   plot          figures/<value>.png: level sets overlaid, error maps (3-D: x3 slices)
#   gates.*       bounds on the worst slice, null = not checked: max_false_safe (the share of nodes the network
#                 calls good and the grid does not), max_false_unsafe, min_iou, min_sign_agreement, max_error
#                 (max |V - V_grid| where |V_grid - level| < band), max_mse
# Renamed: grid_values=<npz> is now reference=file path=<npz>.
defaults:
  - verify_schema
  - _self_
