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
# The values to solve, e.g. values=[reach_2] (a chained value brings the values it is chained to);
# null: those of `value_set`: auto (what neural-ras-ras reads by default: robust mode's values for a
# problem with a disturbance input, the paper's otherwise) | robust | paper | both.
values: null
value_set: auto
reach_avoid: false         # also compute the classic reach-avoid value (target 1, forever obstacle)
plot: true
progress: true
# How the work runs on this machine (neural_ras.runtime.Runtime; no result depends on it): torch intra-op
# threads (null: one below 50000 grid nodes / candidates, else the cores other processes leave free, chosen
# once at start), the compile policy of the grid stages and gradient packers (true | false | auto: compile
# where the modelled time saved beats the compile) and the compile cache (null: TORCHINDUCTOR_CACHE_DIR, else
# ~/.cache/neural_ras/inductor, so a second run on this machine starts warm).
runtime:
  threads: null
  compile: auto
  cache_dir: null
