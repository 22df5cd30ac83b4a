"""NeuralValueFunction: batching, autograd gradients, value-time convention, loading from run folders."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
import torch
import yaml
from train_configs import compose_train

from neural_ras.neural import NeuralValueFunction
from neural_ras.neural.runs import load_value_function
from neural_ras.value import ValueFunction
from neural_ras.workflows.train import train

TINY = [
    "model.width=16",
    "model.depth=2",
    "trainer.max_steps=6",
    "trainer.val_check_interval=3",
    "sampler.batch_size=64",
    "validation.reference=none",
    "logger={}",
    "plot=false",
    "trainer.enable_progress_bar=false",
]


pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def run_dirs(tmp_path_factory):
    root = tmp_path_factory.mktemp("runs")
    reach = train(compose_train(["problem=paper_di1", "value=reach_1", f"output_dir={root / 'reach'}", *TINY]))[0]
    dubins = train(
        compose_train(
            ["problem=paper_dubins", "value=rclvf", "value_settings.horizon=2", "value_settings.rclvf_offset=0.8",
             f"output_dir={root / 'dubins'}", *TINY]
        )
    )[0]
    return {"reach": reach.run_dir, "dubins": dubins.run_dir}


def _double(vf: NeuralValueFunction) -> NeuralValueFunction:
    return NeuralValueFunction(copy.deepcopy(vf.network).double(), vf.spec, chunk_size=vf.chunk_size)


def test_protocol_and_time_convention(run_dirs):
    vf = load_value_function(run_dirs["reach"])
    assert isinstance(vf, ValueFunction)
    assert vf.kind == "reach" and vf.horizon == 1.0
    states = torch.tensor([[0.1, 0.2], [1.5, -1.0]], dtype=torch.float64)
    target = states.norm(dim=-1) - 0.5
    assert torch.allclose(vf.value(states, 0.0), target, atol=1e-6)  # terminal condition at t = 0
    with pytest.raises(ValueError, match="outside"):
        vf.value(states, -1.5)
    with pytest.raises(ValueError, match="outside"):
        vf.value(states, 0.5)
    with pytest.raises(ValueError, match=r"states must be \(N, 2\)"):
        vf.value(torch.zeros(3, 3), 0.0)
    rclvf = load_value_function(run_dirs["dubins"])
    assert rclvf.kind == "rclvf" and math.isinf(rclvf.horizon)
    assert rclvf.meta["a"] == 0.8 and rclvf.meta["gamma"] == 0.2
    x = torch.tensor([[0.0, 0.0, 3.0]], dtype=torch.float64)
    assert torch.equal(rclvf.value(x, 0.0), rclvf.value(x, -7.0))  # converged values ignore t
    assert torch.equal(rclvf.gradients(x, -3.0)[1], torch.zeros(1, dtype=torch.float64))


def test_batched_equals_unbatched_and_numpy_roundtrip(run_dirs):
    vf = load_value_function(run_dirs["reach"])
    states = 4 * torch.rand(257, 2, dtype=torch.float64) - 2
    whole = vf.value(states, -0.3)
    chunked = NeuralValueFunction(vf.network, vf.spec, chunk_size=10).value(states, -0.3)
    single = torch.cat([vf.value(states[i : i + 1], -0.3) for i in range(len(states))])
    assert torch.allclose(whole, chunked, atol=1e-6) and torch.allclose(whole, single, atol=1e-6)
    gx, gt = vf.gradients(states, -0.3)
    cx, ct = NeuralValueFunction(vf.network, vf.spec, chunk_size=7).gradients(states, -0.3)
    assert torch.allclose(gx, cx, atol=1e-5) and torch.allclose(gt, ct, atol=1e-5)
    as_numpy = vf.value(states.numpy(), -0.3)
    assert isinstance(as_numpy, np.ndarray) and np.allclose(as_numpy, whole.numpy(), atol=1e-6)
    assert vf.value(states.float(), -0.3).dtype == torch.float32


@pytest.mark.parametrize("which", ["reach", "dubins"])
def test_evaluate_equals_value_and_gradients_exactly(run_dirs, which):
    vf = load_value_function(run_dirs[which])
    n = vf.network.encoding.state_dim
    gen = torch.Generator().manual_seed(4)
    states = (torch.rand(300, n, generator=gen, dtype=torch.float64) - 0.5) * 5  # off the domain, periodic wraps
    for t in (0.0, -0.4, -1.0):
        for chunked in (vf, NeuralValueFunction(vf.network, vf.spec, chunk_size=64)):
            values, dvdx, dvdt = chunked.evaluate(states, t)
            assert values.shape == (300,) and dvdx.shape == (300, n) and values.dtype == torch.float64
            assert torch.equal(values, vf.value(states, t))
            ref_dvdx, ref_dvdt = vf.gradients(states, t)
            assert torch.equal(dvdx, ref_dvdx) and torch.equal(dvdt, ref_dvdt)
    as_numpy = vf.evaluate(states.numpy(), -0.4)
    assert all(isinstance(a, np.ndarray) for a in as_numpy)
    assert np.array_equal(as_numpy[0], vf.value(states.numpy(), -0.4))


@pytest.mark.parametrize("which", ["reach", "dubins"])
def test_autograd_gradients_match_finite_differences(run_dirs, which):
    vf = _double(load_value_function(run_dirs[which]))
    n = vf.network.encoding.state_dim
    gen = torch.Generator().manual_seed(3)
    states = (torch.rand(20, n, generator=gen, dtype=torch.float64) - 0.5) * 3
    t, eps = -0.4, 1e-6
    dvdx, dvdt = vf.gradients(states, t)
    for d in range(n):
        step = torch.zeros(n, dtype=torch.float64)
        step[d] = eps
        fd = (vf.value(states + step, t) - vf.value(states - step, t)) / (2 * eps)
        assert torch.allclose(dvdx[:, d], fd, atol=1e-6, rtol=1e-5)
    if not vf.spec.stationary:
        fd_t = (vf.value(states, t + eps) - vf.value(states, t - eps)) / (2 * eps)
        assert torch.allclose(dvdt, fd_t, atol=1e-6, rtol=1e-5)


def test_load_errors(run_dirs, tmp_path):
    with pytest.raises(FileNotFoundError, match=r"config\.yaml"):
        load_value_function(tmp_path)
    broken = tmp_path / "broken"
    (broken / "checkpoints").mkdir(parents=True)
    (broken / "config.yaml").write_text((run_dirs["reach"] / "config.yaml").read_text())
    with pytest.raises(FileNotFoundError, match="no checkpoint"):
        load_value_function(broken)
    good = (run_dirs["reach"] / "checkpoints" / "last.ckpt").read_bytes()
    (broken / "checkpoints" / "last.ckpt").write_bytes(good[: len(good) // 2])
    with pytest.raises(ValueError, match="unreadable"):
        load_value_function(broken)
    (broken / "checkpoints" / "last.ckpt").write_bytes(good)
    cfg = yaml.safe_load((run_dirs["reach"] / "config.yaml").read_text())
    cfg["model"]["width"] = 32
    (broken / "config.yaml").write_text(yaml.safe_dump(cfg))
    with pytest.raises(ValueError, match="does not match"):
        load_value_function(broken)
