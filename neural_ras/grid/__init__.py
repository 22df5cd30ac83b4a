"""Grid Hamilton-Jacobi machinery: grids, stencils, time integration, solver, value functions."""
