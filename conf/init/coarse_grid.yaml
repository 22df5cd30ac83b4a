# Warm start: the first `steps` steps regress the network onto the grid value solved on `grid_shape`
# (null: validation.grid_shape) with preset `accuracy`, over `levels` time levels per batch (neural/warm_start.py);
# then residual training as usual.   neural-ras-train experiment=paper_di1_reach_1 init=coarse_grid
kind: coarse_grid
steps: 500
levels: 8
grid_shape: null
accuracy: medium
