"""Where a sound run's proof holds and where it fails: the proven candidates against a reference set (robust
mode's gated set, or none), and the cells that bound the certificate's level (:func:`proof_figure`).

The x1-x2 plane (a point is drawn where some state over the other dims is; 1-D: the axis). Binding cells are
the cells whose bound set a step's level (:attr:`~neural_ras.certification.proof.sweep.Proof.binding`),
coloured by cause: ``unsafe`` (every sweep meets an obstacle or leaves the grid), ``rise`` (the rise bound).
"""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure

from neural_ras.certification.proof.sweep import BINDING_NAMES
from neural_ras.domain import Grid
from neural_ras.plotting.values import OBSTACLE_COLOR, draw_set_outline
from neural_ras.problem import Problem

CAUSE_COLORS = ("tab:red", "tab:orange")


def binding_cells(problem: Problem, refine: int, binding: np.ndarray, reason: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray]:
    """``(centres (B, n), causes (B,))`` of the binding cells (flat indices on the proof's grid of ``refine``,
    -1 for none) and their causes."""
    grid = problem.grid.refined(refine)
    shape = [s if grid.is_periodic(d) else s - 1 for d, s in enumerate(grid.shape)]
    chosen = binding >= 0
    index = np.stack(np.unravel_index(binding[chosen], shape), -1) if chosen.any() else np.zeros((0, grid.ndim), int)
    return np.asarray(grid.lo) + (index + 0.5) * np.asarray(grid.spacings), reason[chosen]


def proof_figure(problem: Problem, candidates: Grid, states: np.ndarray, proven: np.ndarray,
                 binding: tuple[np.ndarray, np.ndarray], reference: np.ndarray | None = None,
                 title: str | None = None) -> Figure:
    """The proven candidates (green) among ``states`` ``(N, n)``, the reference set's states left unproven
    (grey, when ``reference`` ``(N,)`` bool is given) and the binding cells (``binding``, :func:`binding_cells`)."""
    fig, ax = plt.subplots(figsize=(6.4, 5.2))
    plane = states.shape[1] >= 2
    ys = states[:, 1] if plane else np.zeros(len(states))
    if reference is not None:
        missed = reference & ~proven
        ax.scatter(states[missed, 0], ys[missed], s=4, c="0.7", label=f"gated, not proven ({int(missed.sum())})")
    ax.scatter(states[proven, 0], ys[proven], s=4, c="tab:green", label=f"proven ({int(proven.sum())})")
    centres, causes = binding
    for code, name in enumerate(BINDING_NAMES):
        picked = centres[causes == code]
        if len(picked):
            ax.scatter(picked[:, 0], picked[:, 1] if plane else np.zeros(len(picked)), marker="x", s=18,
                       c=CAUSE_COLORS[code], label=f"binding: {name} ({len(picked)} steps)")
    if plane and problem.forever_obstacle is not None:
        draw_set_outline(problem.forever_obstacle, candidates, ax, OBSTACLE_COLOR)
    ax.set_xlabel("x1")
    ax.set_ylabel("x2" if plane else "")
    ax.set_title(title or f"{problem.name}: sound mode")
    ax.legend(fontsize=7, loc="best")
    return fig
