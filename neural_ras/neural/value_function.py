"""Trained value networks behind the :class:`neural_ras.value.ValueFunction` protocol.

Conventions: value time ``t <= 0`` (terminal time 0); the network takes time-to-go ``tau = -t``.
A finite-horizon value (reach, avoid) of horizon ``T`` is defined for ``t in [-T, 0]``. A converged
value (avoid_forever, rclvf) was trained on ``tau in [0, T]`` past convergence and is read at
``tau = T`` for every ``t <= 0``, with ``dV/dt = 0``; its ``horizon`` is ``inf``. A value time ``t > 0``
or NaN (and below ``-T`` for a finite horizon), beyond round-off, is a ValueError.
Robust mode's chained values (``chain_i``, ``finish``) have kind ``reach_avoid`` (or ``reach``) like their
grid counterparts, and ``finish`` carries ``meta['im_level']``, the ``l*`` its target was built at.
Signs: ``V <= 0`` is good for every kind. Shapes: states ``(N, n)`` -> values ``(N,)``,
``dV/dx`` ``(N, n)``, ``dV/dt`` ``(N,)``. Queries run in chunks of ``chunk_size`` states so memory
stays bounded; tensors come back on the caller's device and dtype, NumPy input gives NumPy output.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch
from torch import Tensor

from neural_ras.neural.residuals import ValueSpec
from neural_ras.neural.siren import ValueNetwork


class NeuralValueFunction:
    """A :class:`ValueNetwork` queried in value time.

    Args:
        network: the trained network (``V(x, tau)``).
        spec: its :class:`ValueSpec`.
        device: where the network runs (default: where its parameters are).
        chunk_size: states per forward pass (``>= 1``).
    """

    def __init__(
        self, network: ValueNetwork, spec: ValueSpec, device: torch.device | str | None = None, chunk_size: int = 65536
    ) -> None:
        if chunk_size < 1:
            raise ValueError(f"chunk_size must be >= 1, got {chunk_size}")
        self.network = network if device is None else network.to(device)
        self.spec = spec
        self.chunk_size = int(chunk_size)
        self.kind = spec.kind
        self.horizon = math.inf if spec.stationary else spec.horizon
        self.meta: dict[str, Any] = {"name": spec.name, "training_horizon": spec.horizon}
        if spec.kind == "rclvf":
            self.meta.update(gamma=spec.gamma, a=spec.offset, divergence_cap=spec.cap)
        if spec.chained is not None and spec.chained.finish_level() is not None:
            self.meta["im_level"] = spec.chained.finish_level()

    @property
    def device(self) -> torch.device:
        return next(self.network.parameters()).device

    def _tau(self, t: float) -> float:
        """Time-to-go of value time ``t``: ``-t`` on ``[-T, 0]`` (``T`` for a converged value, any ``t <= 0``);
        NaN, ``t > 0`` or (finite horizon) ``t < -T`` beyond round-off is a ValueError."""
        t = float(t)
        start = -math.inf if self.spec.stationary else -self.spec.horizon
        if math.isnan(t) or not start - 1e-9 <= t <= 1e-9:
            raise ValueError(f"value time t={t} outside [{start:g}, 0] of {self.spec.name} (value time t <= 0)")
        return self.spec.horizon if self.spec.stationary else -t

    def _prepare(self, states: Tensor | np.ndarray) -> tuple[Tensor, bool, torch.dtype, torch.device]:
        is_numpy = not isinstance(states, Tensor)
        tensor = torch.as_tensor(np.asarray(states)) if is_numpy else states
        if tensor.ndim != 2 or tensor.shape[1] != self.network.encoding.state_dim:
            raise ValueError(
                f"states must be (N, {self.network.encoding.state_dim}), got shape {tuple(tensor.shape)}"
            )
        dtype = tensor.dtype if tensor.is_floating_point() else torch.float64
        return tensor, is_numpy, dtype, tensor.device

    def _chunks(self, states: Tensor, t: float, grads: bool) -> list[tuple[Tensor, ...]]:
        tau_value = self._tau(t)
        param = next(self.network.parameters())
        out = []
        for chunk in torch.split(states, self.chunk_size):
            x = chunk.to(device=param.device, dtype=param.dtype)
            tau = torch.full((x.shape[0],), tau_value, device=param.device, dtype=param.dtype)
            if grads:
                values, dvdx, dvdtau = self.network.with_gradients(x, tau)
                dvdt = torch.zeros_like(dvdtau) if self.spec.stationary else -dvdtau
                out.append((values.detach(), dvdx.detach(), dvdt.detach()))
            else:
                with torch.no_grad():
                    out.append((self.network(x, tau),))
        return out

    grid = None
    """Defined everywhere: no node grid (:class:`~neural_ras.value.ValueFunction`)."""

    def value(self, states: Tensor | np.ndarray, t: float = 0.0) -> Tensor | np.ndarray:
        """``V(x, t)``: ``(N, n)`` -> ``(N,)``."""
        tensor, is_numpy, dtype, device = self._prepare(states)
        values = torch.cat([c[0] for c in self._chunks(tensor, t, grads=False)]) if len(tensor) else tensor.new_zeros(0)
        values = values.to(device=device, dtype=dtype)
        return values.numpy() if is_numpy else values

    def gradients(self, states: Tensor | np.ndarray, t: float = 0.0) -> tuple[Tensor, Tensor] | tuple[np.ndarray, ...]:
        """``(dV/dx (N, n), dV/dt (N,))`` by autograd (``dV/dt = -dV/dtau``; 0 for converged values)."""
        _, dvdx, dvdt = self.evaluate(states, t)
        return dvdx, dvdt

    def evaluate(
        self, states: Tensor | np.ndarray, t: float = 0.0
    ) -> tuple[Tensor, Tensor, Tensor] | tuple[np.ndarray, ...]:
        """``(V (N,), dV/dx (N, n), dV/dt (N,))`` from one forward pass and one backward pass per
        chunk; equal to :meth:`value` and :meth:`gradients`."""
        tensor, is_numpy, dtype, device = self._prepare(states)
        parts = self._chunks(tensor, t, grads=True)
        out = tuple(torch.cat([p[k] for p in parts]).to(device=device, dtype=dtype) for k in range(3))
        return tuple(o.numpy() for o in out) if is_numpy else out
