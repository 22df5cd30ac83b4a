# Grid solver settings (neural_ras.grid.settings.SolverSettings), shared by neural-ras-grid and neural-ras-ras.
_target_: neural_ras.grid.settings.SolverSettings
accuracy: very_high        # low | medium | high | very_high (WENO5 + TVD-RK3), hj_reachability's presets
scheme: null               # override: upwind1 | eno2 | weno3 | weno5
rk_order: null             # override: 1 | 2 | 3
dissipation: global        # global | local Lax-Friedrichs
cfl: 0.75
dtype: float64
device: cpu
convergence_tol: 1.0e-4    # converged kinds stop when the sup-norm change per unit time falls below this
max_horizon: 100.0         # ... or at this time-to-go
divergence_cap: 100.0      # R-CLVF values reaching it are frozen there (outside D_gamma)
offset_margin: null        # R-CLVF a = min V_0 + offset_margin (null: 2 grid cells of ||x - p||)
chain_margin_cells: 1.0    # robust mode: chained targets ask the next value for W <= -(cells x its change per cell)
control_reserve: null      # robust mode: chained / finish values are solved with (1 - reserve) of the control box
                           # (null: 0.1 with a disturbance input, 0 without one)
