# neural-ras-grid: compute every grid value function a problem's Algorithm 1 needs.
#   neural-ras-grid problem=paper_di1 grid.shape=[101,101] solver.accuracy=high
defaults:
  - problem: paper_di1
  - paths: default
  - hydra: default
  - _self_

task_name: grid
# Deterministic folder so that neural-ras-ras finds the values: <output_root>/grid/<problem>.
output_dir: ${paths.output_root}/grid/${problem.name}
# Overrides of the problem's grid (null keeps the problem's own).
grid:
  lo: null
  hi: null
  shape: null
solver:
  accuracy: very_high      # low | medium | high | very_high (WENO5 + TVD-RK3)
  scheme: null             # override: upwind1 | eno2 | weno3 | weno5
  rk_order: null           # override: 1 | 2 | 3
  dissipation: global      # global | local Lax-Friedrichs
  cfl: 0.75
  dtype: float64
  device: cpu
  compile: auto            # true | false | auto (compile where a compiler is available)
reach_avoid: false         # also compute the classic reach-avoid value (target 1, forever obstacle)
plot: true
progress: true
