"""Sine-activated networks (SIREN, Sitzmann et al. 2020) and the input encoding of value networks.

A value network maps ``(x, tau)`` to a scalar, where ``x`` is the state ``(..., n)`` and
``tau = -t >= 0`` the time-to-go (value time ``t <= 0``; only
:class:`neural_ras.neural.value_function.NeuralValueFunction` converts between the two).

:class:`InputEncoding` normalises every non-periodic state dim over the problem's domain to
``[-1, 1]``, encodes every periodic dim ``theta`` as ``(sin theta', cos theta')`` with
``theta' = 2 pi (theta - lo) / period`` (so the network is continuous across the seam) and maps
``tau in [0, horizon]`` to ``[-1, 1]``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import Tensor, nn


class SineLayer(nn.Module):
    """``y = sin(omega_0 (W x + b))`` with the SIREN initialisation.

    The first layer draws ``W ~ U(-1/in, 1/in)``; the others ``W ~ U(-sqrt(6/in)/omega_0, +sqrt(6/in)/omega_0)``,
    which keeps the pre-activations ``omega_0 (W x + b)`` close to a unit-variance normal at every depth
    and the activations arcsine-distributed on ``[-1, 1]``.

    Args:
        in_features, out_features: layer sizes (``>= 1``).
        is_first: whether this is the input layer (changes the weight range).
        omega_0: frequency factor (``> 0``; 30 in the SIREN paper).
    """

    def __init__(self, in_features: int, out_features: int, is_first: bool = False, omega_0: float = 30.0) -> None:
        super().__init__()
        if in_features < 1 or out_features < 1:
            raise ValueError(f"SineLayer sizes must be >= 1, got in={in_features}, out={out_features}")
        if not omega_0 > 0:
            raise ValueError(f"omega_0 must be > 0, got {omega_0}")
        self.in_features = int(in_features)
        self.is_first = bool(is_first)
        self.omega_0 = float(omega_0)
        self.linear = nn.Linear(in_features, out_features)
        self.reset_parameters()

    def weight_bound(self) -> float:
        """Half-width of the uniform weight distribution."""
        if self.is_first:
            return 1.0 / self.in_features
        return math.sqrt(6.0 / self.in_features) / self.omega_0

    def reset_parameters(self) -> None:
        """SIREN initialisation. The first layer's bias is ``U(-1/sqrt(in), 1/sqrt(in))`` (PyTorch's, a spread
        of phases); hidden biases share the weights' range so that pre-activations stay ~ N(0, 1)."""
        bound = self.weight_bound()
        with torch.no_grad():
            self.linear.weight.uniform_(-bound, bound)
            b = 1.0 / math.sqrt(self.in_features) if self.is_first else bound
            self.linear.bias.uniform_(-b, b)

    def pre_activation(self, inputs: Tensor) -> Tensor:
        """``omega_0 (W x + b)``: ``(..., in)`` -> ``(..., out)``, the scaling folded into the matrix product."""
        flat = inputs.reshape(-1, inputs.shape[-1])
        omega = self.omega_0
        pre = torch.addmm(self.linear.bias, flat, self.linear.weight.t(), beta=omega, alpha=omega)
        return pre.reshape(*inputs.shape[:-1], pre.shape[-1])

    def forward(self, inputs: Tensor) -> Tensor:
        """``(..., in)`` -> ``(..., out)``."""
        return torch.sin(self.pre_activation(inputs))


class Siren(nn.Module):
    """``depth`` sine layers of ``width`` units and a linear output layer.

    Args:
        in_features: input size (``>= 1``).
        width: hidden units per layer (``>= 1``).
        depth: number of hidden sine layers (``>= 1``).
        out_features: output size (``>= 1``).
        omega_0: frequency of the hidden layers (``> 0``).
        first_omega_0: frequency of the first layer (default ``omega_0``).
    """

    def __init__(
        self,
        in_features: int,
        width: int,
        depth: int,
        out_features: int = 1,
        omega_0: float = 30.0,
        first_omega_0: float | None = None,
    ) -> None:
        super().__init__()
        sizes = {"in_features": in_features, "width": width, "depth": depth, "out_features": out_features}
        for name, value in sizes.items():
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"Siren {name} must be an integer >= 1, got {value!r}")
        first = omega_0 if first_omega_0 is None else first_omega_0
        layers: list[nn.Module] = [SineLayer(in_features, width, is_first=True, omega_0=first)]
        layers += [SineLayer(width, width, is_first=False, omega_0=omega_0) for _ in range(depth - 1)]
        self.hidden = nn.Sequential(*layers)
        self.output = nn.Linear(width, out_features)
        bound = math.sqrt(6.0 / width) / omega_0
        with torch.no_grad():
            self.output.weight.uniform_(-bound, bound)
            self.output.bias.zero_()

    def forward(self, inputs: Tensor) -> Tensor:
        """``(..., in_features)`` -> ``(..., out_features)``."""
        return self.output(self.hidden(inputs))


class InputEncoding(nn.Module):
    """States and time-to-go -> network inputs in ``[-1, 1]``.

    Args:
        lo, hi: the domain, ``n`` entries (periodic dims: one period ``[lo, hi)``).
        periodic_dims: dims encoded as ``(sin, cos)``.
        horizon: ``T > 0``, the largest time-to-go; None for a network without a time input.

    ``forward(states (..., n), tau (...)) -> (..., features)`` with
    ``features = (n - len(periodic_dims)) + 2 len(periodic_dims) + (1 if horizon else 0)``.
    """

    def __init__(
        self, lo: Sequence[float], hi: Sequence[float], periodic_dims: Sequence[int] = (), horizon: float | None = None
    ) -> None:
        super().__init__()
        if len(lo) != len(hi) or not lo:
            raise ValueError(f"encoding domain lo {list(lo)} and hi {list(hi)} must have the same length >= 1")
        if any(not a < b for a, b in zip(lo, hi)):
            raise ValueError(f"encoding domain needs lo < hi, got lo {list(lo)}, hi {list(hi)}")
        if horizon is not None and not horizon > 0:
            raise ValueError(f"horizon must be > 0 (or None for no time input), got {horizon}")
        n = len(lo)
        self.periodic_dims = tuple(int(d) for d in periodic_dims)
        if any(not 0 <= d < n for d in self.periodic_dims):
            raise ValueError(f"periodic_dims {list(self.periodic_dims)} outside 0..{n - 1}")
        self.plain_dims = tuple(d for d in range(n) if d not in self.periodic_dims)
        self.state_dim = n
        self.horizon = None if horizon is None else float(horizon)
        self.register_buffer("lo", torch.tensor([float(v) for v in lo]))
        self.register_buffer("hi", torch.tensor([float(v) for v in hi]))

    @property
    def num_features(self) -> int:
        """Size of the encoded input."""
        return len(self.plain_dims) + 2 * len(self.periodic_dims) + (1 if self.horizon is not None else 0)

    def forward(self, states: Tensor, tau: Tensor | None = None) -> Tensor:
        if states.shape[-1] != self.state_dim:
            raise ValueError(f"states have {states.shape[-1]} dims, the encoding expects {self.state_dim}")
        lo = self.lo.to(states.dtype)
        hi = self.hi.to(states.dtype)
        parts: list[Tensor] = []
        if self.plain_dims:
            dims = list(self.plain_dims)
            parts.append(2.0 * (states[..., dims] - lo[dims]) / (hi[dims] - lo[dims]) - 1.0)
        if self.periodic_dims:
            dims = list(self.periodic_dims)
            angle = 2.0 * math.pi * (states[..., dims] - lo[dims]) / (hi[dims] - lo[dims])
            parts += [torch.sin(angle), torch.cos(angle)]
        if self.horizon is not None:
            if tau is None:
                raise ValueError("this encoding has a time input: pass tau (time-to-go)")
            parts.append((2.0 * tau / self.horizon - 1.0).unsqueeze(-1).to(states.dtype))
        return torch.cat(parts, dim=-1)

    def jacobian(self, states: Tensor) -> Tensor:
        """``d features / d (x, tau)`` at states ``(N, n)`` as ``(n + 1, N, features)``: row ``d < n`` is the
        derivative along state dim ``d``, row ``n`` along ``tau``, each in the feature order of :meth:`forward`
        (a constant for plain dims and ``tau``; ``(cos, -sin)`` times the angle's scale for periodic dims)."""
        if self.horizon is None:
            raise ValueError("this encoding has no time input: its Jacobian has no tau row")
        n, count = self.state_dim, states.shape[0]
        jac = states.new_zeros(n + 1, count, self.num_features)
        span = (self.hi - self.lo).to(states.dtype)
        for col, d in enumerate(self.plain_dims):
            jac[d, :, col] = 2.0 / span[d]
        first = len(self.plain_dims)
        for k, d in enumerate(self.periodic_dims):
            scale = 2.0 * math.pi / span[d]
            angle = scale * (states[:, d] - self.lo[d].to(states.dtype))
            jac[d, :, first + k] = scale * torch.cos(angle)
            jac[d, :, first + len(self.periodic_dims) + k] = -scale * torch.sin(angle)
        jac[n, :, -1] = 2.0 / self.horizon
        return jac


class ValueNetwork(nn.Module):
    """``V(x, tau)`` from an :class:`InputEncoding` and a :class:`Siren`.

    ``boundary="exact"`` (default) imposes the terminal condition by construction:
    ``V = l(x) + (tau / T) * output_scale * g(NN(x, tau))``, so ``V(x, 0) = l(x)`` exactly.
    ``boundary="soft"`` gives ``V = l(x) + output_scale * g(NN(x, tau))``, trained with a terminal loss.
    ``g`` is the identity, or with ``side = +1`` the softplus (``V >= l``: avoid values ``V >= c``, the
    R-CLVF ``V >= h``) and with ``side = -1`` its mirror ``-softplus(-z)`` (``V <= l``: reach tubes
    ``V <= r``): the value's one-sided bound by construction (:meth:`squash`).

    Args:
        encoding: the input encoding (with ``horizon = T``).
        siren: network with ``encoding.num_features`` inputs and one output.
        terminal: ``l(x)``, ``(..., n) -> (...)``.
        output_scale: multiplies the network output (value units).
        boundary: ``"exact"`` or ``"soft"``.
        side: ``0`` (no bound), ``+1`` (``V >= l``) or ``-1`` (``V <= l``).
    """

    def __init__(
        self,
        encoding: InputEncoding,
        siren: Siren,
        terminal,
        output_scale: float = 1.0,
        boundary: str = "exact",
        side: int = 0,
    ) -> None:
        super().__init__()
        if boundary not in ("exact", "soft"):
            raise ValueError(f"boundary must be 'exact' or 'soft', got {boundary!r}")
        if side not in (-1, 0, 1):
            raise ValueError(f"side must be -1, 0 or +1, got {side!r}")
        self.side = int(side)
        if encoding.horizon is None:
            raise ValueError("a value network needs an encoding with a horizon (time-to-go input)")
        if not output_scale > 0:
            raise ValueError(f"output_scale must be > 0, got {output_scale}")
        self.encoding = encoding
        self.siren = siren
        self.terminal = terminal
        self.output_scale = float(output_scale)
        self.boundary = boundary

    @property
    def horizon(self) -> float:
        """``T``."""
        return float(self.encoding.horizon)

    def squash(self, raw: Tensor) -> tuple[Tensor, Tensor]:
        """``(g(z), g'(z))`` of the SIREN output ``z`` (the identity and 1 without a side)."""
        if self.side == 0:
            return raw, torch.ones_like(raw)
        return self.side * nn.functional.softplus(self.side * raw), torch.sigmoid(self.side * raw)

    def forward(self, states: Tensor, tau: Tensor) -> Tensor:
        """``V``: states ``(N, n)``, tau ``(N,)`` -> ``(N,)``."""
        out = self.siren(self.encoding(states, tau)).squeeze(-1)
        if self.side:
            out = self.squash(out)[0]
        out = out * self.output_scale
        if self.boundary == "exact":
            out = out * (tau / self.horizon)
        return self.terminal(states) + out

    def with_gradients(self, states: Tensor, tau: Tensor, create_graph: bool = False) -> tuple[Tensor, Tensor, Tensor]:
        """``(V (N,), dV/dx (N, n), dV/dtau (N,))`` by autograd (inputs are detached first)."""
        with torch.enable_grad():
            states = states.detach().requires_grad_(True)
            tau = tau.detach().requires_grad_(True)
            values = self(states, tau)
            dvdx, dvdtau = torch.autograd.grad(values.sum(), (states, tau), create_graph=create_graph)
        return values, dvdx, dvdtau
