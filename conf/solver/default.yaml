# The grid solver's settings (neural_ras.grid.settings.SolverSettings; its defaults, written there once):
# WENO5 + TVD-RK3 (accuracy very_high), global Lax-Friedrichs, CFL 0.75, float64. A solver option of another
# name in this folder is a preset: `solver=<name>` picks it, `solver.<key>=...` overrides one key.
