"""The terminal function of a trained robust value (``chain_i``, ``finish``), held in the network.

A robust value's target is given by another value function (the value it is chained to,
:mod:`neural_ras.chaining`): ``chain_i``'s is ``max(r_i, W + m)``, ``finish``'s ``V_gamma - l* + m``,
with the node field ``W + m`` (or ``V_gamma - l* + m``) computed once on the problem grid by
:func:`neural_ras.chaining.target_field`, from a grid file or a trained run. :class:`ChainedTerminal`
interpolates that field multilinearly (differentiable in the states, as the training residual's
``dl/dx`` needs) and keeps it as a buffer, so a checkpoint holds it and a trained run is rebuilt from
its folder alone, whatever happens to the value it was chained to.

Signs: ``<= 0`` is good (in the target, out of the obstacle). Shapes: states ``(..., n)`` -> ``(...)``.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch
from torch import Tensor, nn

from neural_ras.domain import Grid

StateFunction = Callable[[Tensor], Tensor]


class ChainedTerminal(nn.Module):
    """``l(x) = max(target(x), obstacle(x))`` of a robust value, ``target = max(own(x), field(x))``.

    Args:
        grid: the problem grid the field lives on.
        field: ``(*grid.shape)`` node values of the chained part of the target (None: zeros, to be
            filled by a checkpoint's ``load_state_dict``).
        own: the value's own target function ``r_i`` (``chain_i``), None for ``finish``.
        obstacle: the robust obstacle (:meth:`~neural_ras.problem.Problem.robust_obstacle_function`),
            None where the problem has none.
        im_level: ``l*`` of the finish target (None for ``chain_i``).
    """

    def __init__(
        self,
        grid: Grid,
        field: Tensor | None,
        own: StateFunction | None,
        obstacle: StateFunction | None,
        im_level: float | None = None,
    ) -> None:
        super().__init__()
        if field is None:
            field = torch.zeros(grid.shape, dtype=torch.float64)
        if tuple(field.shape) != grid.shape:
            raise ValueError(f"the chained target field has shape {tuple(field.shape)}, expected the grid's "
                             f"{grid.shape}")
        if not bool(torch.isfinite(field).all()):
            raise ValueError("the chained target field has non-finite node values (the value it is chained to "
                             "is undefined somewhere on the grid)")
        self.grid = grid
        self.own = own
        self.obstacle_function = obstacle
        self.register_buffer("field", field.detach().clone())
        self.register_buffer("im_level", torch.tensor(math.nan if im_level is None else float(im_level)))

    def chained(self, states: Tensor) -> Tensor:
        """The interpolated field at ``states (..., n)``: ``(...)``."""
        flat = states.reshape(-1, self.grid.ndim)
        values = self.grid.interpolate(self.field, flat)
        return values.to(states.dtype).reshape(states.shape[:-1])

    def target(self, states: Tensor) -> Tensor:
        """``max(own, field)`` (``field`` alone for ``finish``): ``(..., n) -> (...)``."""
        chained = self.chained(states)
        return chained if self.own is None else torch.maximum(self.own(states), chained)

    def obstacle(self, states: Tensor) -> Tensor | None:
        """The robust obstacle at ``states`` (None without one)."""
        return None if self.obstacle_function is None else self.obstacle_function(states)

    def forward(self, states: Tensor) -> Tensor:
        """``max(target, obstacle)``: ``(..., n) -> (...)``."""
        target = self.target(states)
        obstacle = self.obstacle(states)
        return target if obstacle is None else torch.maximum(target, obstacle)

    def finish_level(self) -> float | None:
        """``l*`` of the finish target, None for ``chain_i``."""
        level = float(self.im_level)
        return None if math.isnan(level) else level
