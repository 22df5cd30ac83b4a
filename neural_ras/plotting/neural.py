"""Neural level sets over grid level sets (matplotlib; never shows, returns what it drew)."""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor

from neural_ras.domain import Grid


def plot_neural_vs_grid(
    grid: Grid,
    neural: Tensor,
    reference: Tensor | None,
    level: float = 0.0,
    ax: Any = None,
    title: str | None = None,
    slice_index: int | None = None,
) -> Any:
    """Draw ``{V = level}`` of the network (solid) over the grid reference's (dashed).

    Args:
        grid: 1-D, 2-D or 3-D grid of the node values.
        neural, reference: ``grid.shape`` node values (reference may be None).
        level: the contour level (0 for reach/avoid sets, the I_M level for R-CLVF sets).
        ax: a matplotlib axes (new figure when None).
        slice_index: for 3-D grids, the index along the last dim shown (default: the middle).

    Returns:
        The axes. 1-D grids show the value curves and the level line instead of contours.
    """
    import matplotlib.pyplot as plt

    if ax is None:
        _, ax = plt.subplots(figsize=(5, 4.5))
    if grid.ndim not in (1, 2, 3):
        raise ValueError(f"plot_neural_vs_grid draws 1-D to 3-D grids, got {grid.ndim}-D")
    neural = neural.detach().to(torch.float64).cpu()
    reference = None if reference is None else reference.detach().to(torch.float64).cpu()
    if grid.ndim == 3:
        k = grid.shape[2] // 2 if slice_index is None else slice_index
        neural = neural[..., k]
        reference = None if reference is None else reference[..., k]
        title = f"{title or ''} (x3 = {float(grid.axis(2)[k]):.2f})".strip()
    if grid.ndim == 1:
        x = grid.axis(0).numpy()
        ax.plot(x, neural.numpy(), "C0-", label="neural")
        if reference is not None:
            ax.plot(x, reference.numpy(), "k--", label="grid")
        ax.axhline(level, color="C3", lw=0.8, label=f"level {level:.3g}")
        ax.set_xlabel("x")
        ax.set_ylabel("V")
        ax.legend()
    else:
        x, y = (a.numpy() for a in grid.axes()[:2])
        ax.contour(x, y, neural.T.numpy(), levels=[level], colors="C0", linewidths=1.5)
        if reference is not None and bool(torch.isfinite(reference).any()):
            ref = torch.nan_to_num(reference, nan=float(level) + 1e6, posinf=float(level) + 1e6)
            ax.contour(x, y, ref.T.numpy(), levels=[level], colors="k", linestyles="--", linewidths=1.2)
        ax.plot([], [], "C0-", label="neural")
        ax.plot([], [], "k--", label="grid")
        ax.set_xlabel("x1")
        ax.set_ylabel("x2")
        ax.set_aspect("equal")
        ax.legend(loc="upper right")
    if title:
        ax.set_title(title)
    return ax
