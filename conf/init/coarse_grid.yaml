# Warm start: the first `steps` steps regress the network onto the grid value solved on `grid_shape`
# (null: validation.grid_shape) with preset `accuracy`, over `levels` time levels per batch (neural/warm_start.py);
# then residual training as usual (levels, grid_shape, accuracy: neural_ras.neural.options.InitOptions' defaults).
#   neural-ras-train experiment=paper_di1_reach_1 init=coarse_grid
defaults:
  - base_init
  - _self_
kind: coarse_grid
steps: 500
