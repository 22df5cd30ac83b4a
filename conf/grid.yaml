# neural-ras-grid: compute the grid value functions a problem's Algorithm 1 needs (values=[...]: only those).
#   neural-ras-grid problem=paper_di1 grid.shape=[101,101] solver.accuracy=high
#   neural-ras-grid problem=paper_dubins_pi values=[reach_2]
#   neural-ras-grid problem=paper_di3 value_set=both         # robust and paper mode's values
#   neural-ras-grid ... --cfg job                             # print the composed config, defaults included
#
# The sections' defaults live in Python, each written once (the schema: neural_ras/workflows/config_store.py):
#   solver   the grid solver (neural_ras.grid.settings.SolverSettings): accuracy (low | medium | high |
#            very_high: hj_reachability's presets, very_high = WENO5 + TVD-RK3), scheme and rk_order overrides,
#            dissipation (global | local Lax-Friedrichs), cfl, dtype, device, convergence_tol and max_horizon
#            of the converged kinds, divergence_cap (R-CLVF values reaching it are outside D_gamma),
#            offset_margin (R-CLVF a = min V_0 + margin; null: 2 cells of ||x - p||), rclvf_convergence (where
#            the R-CLVF's convergence is tested: read = the levels a RAS run reads, from the I_M level to the
#            largest over the last target, and the nodes within 2 cells; grid = every node below the cap),
#            chain_margin_cells and control_reserve of robust mode's chained values (null: 0.1 with a
#            disturbance input, else 0)
#   runtime  how the work runs (neural_ras.runtime.Runtime; no result depends on it): threads (null: one below
#            50000 grid nodes, else the cores other processes leave free, chosen once at start), compile
#            (true | false | auto: compile the stages and gradient packers where the modelled time saved beats
#            the compile), cache_dir (null: TORCHINDUCTOR_CACHE_DIR, else ~/.cache/neural_ras/inductor, so
#            a second run on this machine starts warm) and memory_limit (bytes; null: the memory available at
#            start; values whose estimate exceeds it are refused before the first solve, neural_ras.budgets)
# Renamed: mode -> value_set, threads -> runtime.threads, solver.compile -> runtime.compile.
defaults:
  - grid_schema
  - problem: paper_di1
  - solver: default
  - grid_overrides@grid: none
  - paths: default
  - hydra: default
  - override hydra/job_logging: console   # the log file opens once the checks pass
  - _self_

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

# Hydra's own settings; --help lists this tool's config groups only (neural_ras.configs.TOOL_GROUPS).
hydra:
  run:
    dir: .   # Hydra creates its run folder before any check; the tool makes output_dir itself once they pass
  help:
    app_name: neural-ras-grid
    header: |
      neural-ras-grid: compute the grid value functions a problem's Algorithm 1 needs (values=[...]: only those).
        neural-ras-grid problem=paper_di1 grid.shape=[101,101] solver.accuracy=high
        neural-ras-grid problem=paper_dubins_pi values=[reach_2]
        neural-ras-grid problem=paper_di3 value_set=both
    footer: |
      Exit codes: 0 success, 2 bad input (one line on stderr naming the key or file), 3 an internal error.
      conf/grid.yaml documents every key; `--cfg job` prints the composed config; --hydra-help: Hydra's options.
    template: |
      ${hydra.help.header}
      == Config groups (group=option) ==
      ${tool_groups:grid}

      == Config (override any key: key=value) ==
      $CONFIG
      ${hydra.help.footer}
