"""Input derivatives of a value network in closed form, for the HJI residual and its training.

The residual needs ``V``, ``dV/dx`` and ``dV/dtau`` at every collocation point, and training
differentiates the residual again with respect to the parameters. Autograd gets the input
derivatives from a backward pass built with ``create_graph=True`` and then differentiates through
that pass, operation by operation. Here the derivatives are written out as ordinary tensor
operations, from the closed form of a sine layer's Jacobian: a layer
``y = sin(z)``, ``z = omega (W y_prev + b)`` has ``dy/dy_prev = diag(omega cos z) W``. The parameter
gradient of a loss on the result is then one first-order backward pass.

Two ways of chaining these Jacobians (both equal autograd's derivatives up to round-off):

* ``reverse``: the vector-Jacobian product from the output down,
  ``g_L = W_out``, ``g_{k-1} = (g_k * cos z_k) (omega W_k)``, then ``dNN/du = g_0 . de/du`` for
  ``u = (x, tau)``; one extra stream of the network's width, whatever the state dimension;
* ``forward``: the tangents ``de/du`` carried up with the values,
  ``J_k = cos z_k * (J_{k-1} (omega W_k)^T)``, then ``dNN/du = J_L W_out^T``; ``n + 1`` extra
  streams, against ``reverse``'s one.

With ``NN`` and ``dNN/du`` (passed through the network's one-sided squash ``g`` where it has one:
``g(NN)``, ``g'(NN) dNN/du``), :class:`~neural_ras.neural.siren.ValueNetwork`'s output
``V = l(x) + (tau / T) s NN`` (exact boundary; ``l + s NN`` soft) gives
``dV/dx = dl/dx + (tau / T) s dNN/dx`` and ``dV/dtau = (s / T) NN + (tau / T) s dNN/dtau``.
Each layer's ``sin z`` and ``cos z`` come from one autograd node whose backward reuses them (no
transcendental is evaluated twice). ``dl/dx`` (the terminal function's gradient) has no parameters;
it is taken by autograd once (:func:`terminal_with_gradient`), outside any compiled code.

Shapes: states ``(N, n)``, tau ``(N,)``; ``V (N,)``, ``dV/dx (N, n)``, ``dV/dtau (N,)``; ``dNN/du``
is ``(n + 1, N)`` with row ``n`` along ``tau``. Time is time-to-go ``tau = -t >= 0``.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor

from neural_ras.neural.siren import ValueNetwork

DERIVATIVE_MODES: tuple[str, ...] = ("autograd", "reverse", "forward")


def terminal_with_gradient(terminal: Callable[[Tensor], Tensor], states: Tensor) -> tuple[Tensor, Tensor]:
    """``(l (N,), dl/dx (N, n))`` of a terminal function at ``states (N, n)``, both detached (the
    terminal has no parameters; its gradient is the one autograd gives, kinks included)."""
    with torch.enable_grad():
        x = states.detach().requires_grad_(True)
        values = terminal(x)
        (grad,) = torch.autograd.grad(values.sum(), x)
    return values.detach(), grad


class _SineCosine(torch.autograd.Function):
    """``(sin z, cos z)`` in one node whose backward reuses both (``d/dz = g_s cos z - g_c sin z``), where
    autograd would recompute each transcendental for its own derivative."""

    @staticmethod
    def forward(ctx, pre: Tensor) -> tuple[Tensor, Tensor]:
        sin, cos = torch.sin(pre), torch.cos(pre)
        ctx.save_for_backward(sin, cos)
        return sin, cos

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad_sin: Tensor | None, grad_cos: Tensor | None) -> Tensor:
        sin, cos = ctx.saved_tensors
        if grad_cos is None:
            return grad_sin * cos
        if grad_sin is None:
            return -grad_cos * sin
        return torch.addcmul(grad_sin * cos, grad_cos, sin, value=-1.0)


def siren_reverse(net: ValueNetwork, states: Tensor, tau: Tensor) -> tuple[Tensor, Tensor]:
    """``NN (N,)`` (before the output scale) and ``dNN/du (n + 1, N)`` by the vector-Jacobian chain."""
    y = net.encoding(states, tau)
    cosines = []
    for layer in net.siren.hidden:
        y, cos = _SineCosine.apply(layer.pre_activation(y))
        cosines.append(cos)
    out = net.siren.output
    grad = out.weight
    for layer, cos in zip(reversed(net.siren.hidden), reversed(cosines)):
        grad = (grad * cos) @ (layer.omega_0 * layer.linear.weight)
    nn_grad = (net.encoding.jacobian(states) * grad).sum(-1)
    return torch.addmm(out.bias, y, out.weight.t()).squeeze(-1), nn_grad


def siren_forward(net: ValueNetwork, states: Tensor, tau: Tensor) -> tuple[Tensor, Tensor]:
    """``NN (N,)`` (before the output scale) and ``dNN/du (n + 1, N)`` by tangents carried forward."""
    y = net.encoding(states, tau)
    tangents = net.encoding.jacobian(states)
    for layer in net.siren.hidden:
        y, cos = _SineCosine.apply(layer.pre_activation(y))
        tangents = cos * torch.matmul(tangents, (layer.omega_0 * layer.linear.weight).t())
    out = net.siren.output
    return torch.addmm(out.bias, y, out.weight.t()).squeeze(-1), torch.matmul(tangents, out.weight.t()).squeeze(-1)


def value_with_input_derivatives(
    net: ValueNetwork, states: Tensor, tau: Tensor, terminal: Tensor, terminal_grad: Tensor, mode: str = "reverse"
) -> tuple[Tensor, Tensor, Tensor]:
    """``(V (N,), dV/dx (N, n), dV/dtau (N,))`` of ``net`` at ``states (N, n)``, ``tau (N,)``, given
    ``l(x) (N,)`` and ``dl/dx (N, n)`` (:func:`terminal_with_gradient`), by the closed form ``mode``
    (``reverse`` or ``forward``). Equal to :meth:`~neural_ras.neural.siren.ValueNetwork.with_gradients`
    up to round-off, and differentiable with respect to the parameters by one backward pass."""
    if mode not in ("reverse", "forward"):
        raise ValueError(f"closed-form derivatives are 'reverse' or 'forward', got {mode!r}")
    n = states.shape[-1]
    nn_out, nn_grad = (siren_reverse if mode == "reverse" else siren_forward)(net, states, tau)
    if net.side:
        nn_out, slope = net.squash(nn_out)
        nn_grad = slope * nn_grad
    scale = net.output_scale
    if net.boundary == "exact":
        weight = (scale / net.horizon) * tau
        values = terminal + weight * nn_out
        dvdx = terminal_grad + weight.unsqueeze(-1) * nn_grad[:n].t()
        dvdtau = (scale / net.horizon) * nn_out + weight * nn_grad[n]
    else:
        values = terminal + scale * nn_out
        dvdx = terminal_grad + scale * nn_grad[:n].t()
        dvdtau = scale * nn_grad[n]
    return values, dvdx, dvdtau
