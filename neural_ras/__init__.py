"""neural_ras: certified reach-avoid-stabilize sets from Hamilton-Jacobi value functions.

Grid solvers give the ground truth, sine-activated networks scale past it, and admissible control
sets turn either into a batched forward propagation (Gong, Li, Herbert, Algorithm 1).

The front door (:mod:`neural_ras.api`, imported on the first use of one of its names)::

    import neural_ras as nr

    problem = nr.load_problem("paper_di1")
    values = nr.solve(problem)
    run = nr.ras_set(problem, values)
    nr.ras_figure(problem, run).savefig("ras.png")
"""

from __future__ import annotations

from typing import Any

__version__ = "0.1.0"

FRONT_DOOR = (
    "Ball", "Box", "CertificationSettings", "ControlAffineDynamics", "EmptyIMError", "GateSettings", "Grid",
    "NeuralRunSettings", "Problem", "ProofSettings", "PropagationSettings", "RASRun", "Runtime", "SolverSettings",
    "at_network_offset", "certify", "compare", "define_problem", "load_controller", "load_networks", "load_problem",
    "make_dynamics", "overlap_figure", "prove", "ras_figure", "ras_set", "register_system", "solve", "train",
    "verification_figure",
)
"""The names :mod:`neural_ras.api` lends the package."""

__all__ = [*FRONT_DOOR, "__version__"]


def __getattr__(name: str) -> Any:
    """``neural_ras.<name>`` for a name of the front door: imported from :mod:`neural_ras.api` on first use, so
    that importing any module of the package loads only what that module needs."""
    if name in FRONT_DOOR:
        from neural_ras import api

        return getattr(api, name)
    raise AttributeError(f"module 'neural_ras' has no attribute {name!r}")
