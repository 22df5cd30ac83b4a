"""The grid Hamilton-Jacobi solver (the ground truth): upwind schemes, Lax-Friedrichs Hamiltonian,
TVD-RK steps, run loops, the value kinds and grid value functions. It takes node fields on a
:class:`~neural_ras.domain.Grid` and knows nothing of problems (see :mod:`neural_ras.ground_truth`)."""
