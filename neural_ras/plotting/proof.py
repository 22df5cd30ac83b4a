"""Where a sound run's proof holds: the proven candidates against a reference set (robust mode's gated set, or
none) (:func:`proof_figure`). The x1-x2 plane (a point is drawn where some state over the other dims is; 1-D: the
axis).
"""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure

from neural_ras.domain import Grid
from neural_ras.plotting.values import OBSTACLE_COLOR, draw_set_outline
from neural_ras.problem import Problem


def proof_figure(problem: Problem, candidates: Grid, states: np.ndarray, proven: np.ndarray,
                 reference: np.ndarray | None = None, title: str | None = None) -> Figure:
    """The proven candidates (green) among ``states`` ``(N, n)`` and the reference set's states left unproven
    (grey, when ``reference`` ``(N,)`` bool is given)."""
    fig, ax = plt.subplots(figsize=(6.4, 5.2))
    plane = states.shape[1] >= 2
    ys = states[:, 1] if plane else np.zeros(len(states))
    if reference is not None:
        missed = reference & ~proven
        ax.scatter(states[missed, 0], ys[missed], s=4, c="0.7", label=f"gated, not proven ({int(missed.sum())})")
    ax.scatter(states[proven, 0], ys[proven], s=4, c="tab:green", label=f"proven ({int(proven.sum())})")
    if plane and problem.forever_obstacle is not None:
        draw_set_outline(problem.forever_obstacle, candidates, ax, OBSTACLE_COLOR)
    ax.set_xlabel("x1")
    ax.set_ylabel("x2" if plane else "")
    ax.set_title(title or f"{problem.name}: sound mode")
    ax.legend(fontsize=7, loc="best")
    return fig
