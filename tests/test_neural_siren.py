"""SIREN layers and the value-network input encoding."""

from __future__ import annotations

import math

import pytest
import torch

from neural_ras.neural.siren import InputEncoding, SineLayer, Siren, ValueNetwork


def test_weight_ranges_follow_siren_initialisation():
    first = SineLayer(3, 512, is_first=True, omega_0=30.0)
    hidden = SineLayer(256, 256, is_first=False, omega_0=30.0)
    assert first.linear.weight.abs().max() <= 1 / 3
    assert first.linear.weight.abs().max() > 0.95 / 3
    bound = math.sqrt(6 / 256) / 30
    assert hidden.linear.weight.abs().max() <= bound
    assert hidden.linear.weight.abs().max() > 0.95 * bound


def test_activation_statistics_match_the_siren_paper():
    """SIREN paper, sec. 3.2: the first layer's outputs are arcsine-distributed on [-1, 1]; deeper
    pre-activations ``omega_0 (W x + b)`` are ~ normal with variance ``2 Var(h)`` close to 1 at every depth,
    so activation variances settle at the fixed point ``v = (1 - e^(-4 v)) / 2`` (about 0.40) instead of
    vanishing or exploding."""
    v = 0.5
    for _ in range(200):
        v = (1 - math.exp(-4 * v)) / 2
    torch.manual_seed(0)
    net = Siren(2, width=512, depth=6, omega_0=30.0)
    x = 2 * torch.rand(20000, 2) - 1
    with torch.no_grad():
        h = net.hidden[0](x)
        # arcsine law: variance 1/2 and P(|y| > 0.9) = 1 - 2 asin(0.9) / pi
        assert abs(float(h.var()) - 0.5) < 0.03
        assert abs(float((h.abs() > 0.9).float().mean()) - (1 - 2 * math.asin(0.9) / math.pi)) < 0.03
        for layer in net.hidden[1:]:
            pre = layer.omega_0 * layer.linear(h)
            h = torch.sin(pre)
            assert 0.85 < float(pre.std()) < 1.05
            kurtosis = float(((pre - pre.mean()) ** 4).mean() / pre.var() ** 2)
            assert abs(kurtosis - 3.0) < 0.3
            assert abs(float(h.mean())) < 0.02
            assert abs(float(h.var()) - v) < 0.04


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"width": 0, "depth": 3}, "width must be an integer >= 1"),
        ({"width": 16, "depth": 0}, "depth must be an integer >= 1"),
        ({"width": 16.5, "depth": 2}, "width must be an integer"),
    ],
)
def test_siren_rejects_bad_sizes(kwargs, match):
    with pytest.raises(ValueError, match=match):
        Siren(2, **kwargs)


def test_sine_layer_rejects_bad_omega():
    with pytest.raises(ValueError, match="omega_0 must be > 0"):
        SineLayer(2, 2, omega_0=0.0)


def test_encoding_ranges_and_periodic_seam():
    enc = InputEncoding([-2.0, -2.0, -math.pi], [2.0, 2.0, math.pi], periodic_dims=[2], horizon=4.0)
    assert enc.num_features == 2 + 2 + 1
    states = torch.tensor([[-2.0, 2.0, -math.pi], [0.0, 0.0, math.pi - 1e-7]], dtype=torch.float64)
    feats = enc(states, torch.tensor([0.0, 4.0], dtype=torch.float64))
    assert torch.allclose(feats[0, :2], torch.tensor([-1.0, 1.0], dtype=torch.float64))
    assert torch.allclose(feats[:, 2:4], torch.tensor([[0.0, 1.0], [0.0, 1.0]], dtype=torch.float64), atol=1e-6)
    assert torch.allclose(feats[:, 4], torch.tensor([-1.0, 1.0], dtype=torch.float64))
    net = Siren(enc.num_features, 16, 2).double()
    seam = net(enc(states[1:].clone().fill_(0).index_fill_(1, torch.tensor([2]), -math.pi), torch.zeros(1).double()))
    other = net(enc(states[1:].clone().fill_(0).index_fill_(1, torch.tensor([2]), math.pi), torch.zeros(1).double()))
    assert torch.allclose(seam, other, atol=1e-9)


def test_encoding_errors():
    with pytest.raises(ValueError, match="lo < hi"):
        InputEncoding([1.0], [0.0], horizon=1.0)
    with pytest.raises(ValueError, match="horizon must be > 0"):
        InputEncoding([0.0], [1.0], horizon=-1.0)
    with pytest.raises(ValueError, match="pass tau"):
        InputEncoding([0.0], [1.0], horizon=1.0)(torch.zeros(2, 1))


def test_exact_boundary_condition_holds_by_construction():
    enc = InputEncoding([-2.0, -2.0], [2.0, 2.0], horizon=1.0)
    terminal = lambda x: x.norm(dim=-1) - 0.5  # noqa: E731
    net = ValueNetwork(enc, Siren(enc.num_features, 32, 2), terminal, output_scale=3.0)
    x = 4 * torch.rand(100, 2) - 2
    assert torch.allclose(net(x, torch.zeros(100)), terminal(x))
    assert not torch.allclose(net(x, torch.ones(100)), terminal(x))
    v, dvdx, dvdtau = net.with_gradients(x, torch.full((100,), 0.5))
    assert v.shape == (100,) and dvdx.shape == (100, 2) and dvdtau.shape == (100,)
    with pytest.raises(ValueError, match="boundary must be"):
        ValueNetwork(enc, Siren(enc.num_features, 8, 1), terminal, boundary="hard")
