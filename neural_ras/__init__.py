"""neural_ras: certified reach-avoid-stabilize sets from Hamilton-Jacobi value functions.

Grid solvers give the ground truth, sine-activated networks scale past it, and admissible control
sets turn either into a batched forward propagation (Gong, Li, Herbert, Algorithm 1).
"""

from neural_ras.domain import Grid
from neural_ras.dynamics import ControlAffineDynamics, make_dynamics, register_system
from neural_ras.problem import Problem, load_problem

__version__ = "0.1.0"

__all__ = [
    "ControlAffineDynamics",
    "Grid",
    "Problem",
    "__version__",
    "load_problem",
    "make_dynamics",
    "register_system",
]
