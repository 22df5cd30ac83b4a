"""Saving figures: the one writer every tool's figure goes through."""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
from matplotlib.figure import Figure

from neural_ras.io import atomic_path


def save_figure(fig: Figure, path: str | Path, dpi: int = 110, **savefig_kwargs) -> None:
    """Save ``fig`` to ``path`` through a temporary file (an existing figure is never left half-written)
    and close it."""
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=dpi, **savefig_kwargs)
    plt.close(fig)
