# neural-ras-grid: compute the grid value functions a problem's Algorithm 1 needs (values=[...]: only those).
#   neural-ras-grid problem=paper_di1 grid.shape=[101,101] solver.accuracy=high
#   neural-ras-grid problem=paper_dubins_pi values=[reach_2]
defaults:
  - problem: paper_di1
  - solver: default
  - grid_overrides@grid: none
  - paths: default
  - hydra: default
  - _self_

task_name: grid
# Deterministic folder so that neural-ras-ras finds the values: <output_root>/grid/<problem>.
output_dir: ${paths.output_root}/grid/${file_name:${problem.name},problem.name}
# The values to solve (null: every value Algorithm 1 needs), e.g. values=[reach_2].
values: null
reach_avoid: false         # also compute the classic reach-avoid value (target 1, forever obstacle)
plot: true
progress: true
