"""GridValueFunction: interpolation in space and time, stored gradients, npz files."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from neural_ras.domain import Grid
from neural_ras.grid.packing import central_gradient
from neural_ras.grid.storage import ValueStorage
from neural_ras.grid.value_function import GridValueFunction
from neural_ras.value import ValueFunction

GRID_2D = Grid((-1.0, -2.0), (1.0, 2.0), (11, 21))
GRID_3D = Grid((-1.0, -1.0, -math.pi), (1.0, 1.0, math.pi), (9, 7, 12), periodic_dims=(2,))


def _random_states(grid: Grid, count: int, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    lo, hi = torch.tensor(grid.lo, dtype=torch.float64), torch.tensor(grid.hi, dtype=torch.float64)
    return lo + (hi - lo) * torch.rand(count, grid.ndim, dtype=torch.float64, generator=g)


def _affine_in_space_and_time(grid: Grid, times: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, float]:
    slope = torch.tensor([0.7, -1.3, 0.2][: grid.ndim], dtype=torch.float64)
    rate = 0.4
    frames = torch.stack([(grid.states() * slope).sum(-1) + rate * t + 0.25 for t in times])
    return frames, slope, rate


def test_implements_the_protocol_and_kind_horizon():
    times = torch.tensor([-1.0, -0.5, 0.0], dtype=torch.float64)
    frames, _, _ = _affine_in_space_and_time(GRID_2D, times)
    vf = GridValueFunction(GRID_2D, frames, times, "reach", {"problem": None})
    assert isinstance(vf, ValueFunction)
    assert vf.kind == "reach" and vf.horizon == 1.0
    one = GridValueFunction(GRID_2D, frames[:1], torch.zeros(1), "rclvf", {"a": 0.0})
    assert one.horizon == math.inf


def test_affine_values_gradients_and_time_derivative_are_exact():
    times = torch.tensor([-1.0, -0.6, -0.25, 0.0], dtype=torch.float64)
    frames, slope, rate = _affine_in_space_and_time(GRID_2D, times)
    vf = GridValueFunction(GRID_2D, frames, times, "avoid")
    states = _random_states(GRID_2D, 200)
    for t in (-1.0, -0.8, -0.6, -0.1, 0.0):
        expected = (states * slope).sum(-1) + rate * t + 0.25
        assert torch.allclose(vf.value(states, t), expected, atol=1e-12)
        grad, dv_dt = vf.gradients(states, t)
        assert torch.allclose(grad, slope.expand_as(grad), atol=1e-12)
        assert torch.allclose(dv_dt, torch.full_like(dv_dt, rate), atol=1e-12)
    assert torch.equal(vf.value(states, -1.0 - 1e-12), vf.value(states, -1.0))  # round-off: clamped to [-T, 0]
    assert torch.allclose(vf.frame(-0.8), 0.5 * (frames[0] + frames[1]), atol=1e-12)


def test_multilinear_functions_interpolate_exactly_and_nan_off_grid():
    x = GRID_2D.states()
    frame = (1.0 + 2.0 * x[..., 0]) * (0.5 - x[..., 1]) + 3.0
    vf = GridValueFunction(GRID_2D, frame[None], torch.zeros(1), "avoid_forever")
    states = _random_states(GRID_2D, 300, seed=3)
    expected = (1.0 + 2.0 * states[:, 0]) * (0.5 - states[:, 1]) + 3.0
    assert torch.allclose(vf.value(states, 0.0), expected, atol=1e-12)
    outside = torch.tensor([[1.01, 0.0], [0.0, -2.5]], dtype=torch.float64)
    assert bool(vf.value(outside, 0.0).isnan().all())
    grad, dv_dt = vf.gradients(outside, 0.0)
    assert bool(grad.isnan().all()) and bool(dv_dt.isnan().all())
    grad, dv_dt = vf.gradients(states, -0.3)
    assert bool((dv_dt == 0).all())


def test_periodic_dimension_wraps():
    x = GRID_3D.states()
    frame = x[..., 0] + torch.sin(x[..., 2]) * (1 + x[..., 1])
    vf = GridValueFunction(GRID_3D, frame[None], torch.zeros(1), "rclvf")
    states = _random_states(GRID_3D, 100, seed=4)
    for shift in (2 * math.pi, -4 * math.pi):
        moved = states.clone()
        moved[:, 2] += shift
        assert torch.allclose(vf.value(moved, 0.0), vf.value(states, 0.0), atol=1e-12)
    node = torch.tensor([[GRID_3D.lo[0], 0.0, math.pi]], dtype=torch.float64)  # pi wraps to the node -pi
    assert vf.value(node, 0.0).item() == pytest.approx(float(GRID_3D.lo[0] + math.sin(-math.pi)), abs=1e-12)
    assert not bool(vf.value(states, 0.0).isnan().any())


def test_stored_gradients_are_second_order_including_edges_and_periodic_dims():
    errors = []
    for n in (16, 32, 64):
        grid = Grid((0.0, -math.pi), (1.0, math.pi), (n + 1, n), periodic_dims=(1,))
        x = grid.states()
        frame = torch.exp(x[..., 0]) * torch.sin(x[..., 1])
        grad = central_gradient(frame, grid)
        exact = torch.stack(
            [torch.exp(x[..., 0]) * torch.sin(x[..., 1]), torch.exp(x[..., 0]) * torch.cos(x[..., 1])], -1
        )
        errors.append(float((grad - exact).abs().max()))
    orders = [math.log2(errors[i] / errors[i + 1]) for i in range(2)]
    assert min(orders) > 1.9, (errors, orders)


def test_npz_round_trip(tmp_path):
    times = torch.tensor([-0.3, -0.1, 0.0], dtype=torch.float64)
    frames, _, _ = _affine_in_space_and_time(GRID_3D, times)
    meta = {"problem": "demo", "kind": "reach", "converged": None, "seconds": 1.5}
    vf = GridValueFunction(GRID_3D, frames, times, "reach", meta)
    path = vf.save(tmp_path / "sub" / "reach_1.npz")
    assert sorted(p.name for p in path.parent.iterdir()) == ["reach_1.npz"]  # the temporary file is gone
    with np.load(path) as data:
        for key in ("values", "times", "meta", "lo", "hi", "shape", "periodic_dims", "axis_0", "axis_1", "axis_2"):
            assert key in data.files
    back = GridValueFunction.load(path)
    assert back.kind == "reach" and back.meta == meta and back.grid == GRID_3D
    assert torch.equal(back.values, vf.values) and torch.equal(back.times, vf.times)
    states = _random_states(GRID_3D, 20)
    assert torch.equal(back.gradients(states, -0.2)[0], vf.gradients(states, -0.2)[0])


def test_load_rejects_missing_keys_and_mismatched_shapes(tmp_path):
    vf = GridValueFunction(GRID_2D, torch.zeros(1, *GRID_2D.shape), torch.zeros(1), "avoid_forever")
    path = vf.save(tmp_path / "v.npz")
    with np.load(path) as data:
        arrays = {k: data[k] for k in data.files}
    np.savez(tmp_path / "missing.npz", **{k: v for k, v in arrays.items() if k != "times"})
    with pytest.raises(ValueError, match=r"lacks keys \['times'\]"):
        GridValueFunction.load(tmp_path / "missing.npz")
    np.savez(tmp_path / "bad.npz", **{**arrays, "values": np.zeros((1, 11, 20))})
    with pytest.raises(ValueError, match="do not match"):
        GridValueFunction.load(tmp_path / "bad.npz")
    with pytest.raises(FileNotFoundError):
        GridValueFunction.load(tmp_path / "nothing.npz")


def test_construction_errors_and_dtype_conversion():
    frames = torch.zeros(2, *GRID_2D.shape)
    with pytest.raises(ValueError, match="end at 0"):
        GridValueFunction(GRID_2D, frames, torch.tensor([-1.0, -0.5]), "reach")
    with pytest.raises(ValueError, match="one frame"):
        GridValueFunction(GRID_2D, frames, torch.tensor([-1.0, 0.0]), "rclvf")
    with pytest.raises(ValueError, match="unknown value kind"):
        GridValueFunction(GRID_2D, frames, torch.tensor([-1.0, 0.0]), "stabilize")
    with pytest.raises(ValueError, match=r"values must be \(F"):
        GridValueFunction(GRID_2D, torch.zeros(2, 5, 5), torch.tensor([-1.0, 0.0]), "reach")
    vf = GridValueFunction(GRID_2D, frames, torch.tensor([-1.0, 0.0]), "reach")
    assert vf.dtype == torch.float64
    single = vf.to(dtype=torch.float32)
    assert single.dtype == torch.float32 and single.value(_random_states(GRID_2D, 3), 0.0).dtype == torch.float32
    with pytest.raises(ValueError, match=r"states must be \(N, 2\)"):
        vf.value(torch.zeros(3), 0.0)


def _queries(grid: Grid, count: int, seed: int) -> torch.Tensor:
    """Random states, a quarter of them off the grid, plus NaN states and the corners."""
    g = torch.Generator().manual_seed(seed)
    lo, hi = torch.tensor(grid.lo, dtype=torch.float64), torch.tensor(grid.hi, dtype=torch.float64)
    states = lo - 0.15 * (hi - lo) + 1.3 * (hi - lo) * torch.rand(count, grid.ndim, dtype=torch.float64, generator=g)
    nan = states[:3].clone()
    nan[0, 0] = math.nan
    nan[1, -1] = math.nan
    nan[2] = math.nan
    return torch.cat([states, nan, lo[None], hi[None]])


@pytest.mark.parametrize("grid", [GRID_2D, GRID_3D], ids=["2d", "3d_periodic"])
def test_evaluate_equals_value_and_gradients_exactly(grid):
    times = torch.tensor([-1.0, -0.6, -0.25, 0.0], dtype=torch.float64)
    g = torch.Generator().manual_seed(5)
    frames = torch.randn(len(times), *grid.shape, dtype=torch.float64, generator=g)
    states = _queries(grid, 400, seed=6)
    cases = [
        (GridValueFunction(grid, frames, times, "reach"), (-1.0, -0.8, -0.6, -0.3, 0.0)),
        (GridValueFunction(grid, frames[-1:], torch.zeros(1), "rclvf"), (0.0, -3.0)),
    ]
    for vf, value_times in cases:
        for dtype in (torch.float64, torch.float32):
            typed = vf.to(dtype=dtype)
            for t in value_times:
                values, grad, dv_dt = typed.evaluate(states, t)
                assert values.shape == (len(states),) and grad.shape == (len(states), grid.ndim)
                assert values.dtype == dtype
                torch.testing.assert_close(values, typed.value(states, t), rtol=0, atol=0, equal_nan=True)
                ref_grad, ref_dv_dt = typed.gradients(states, t)
                torch.testing.assert_close(grad, ref_grad, rtol=0, atol=0, equal_nan=True)
                torch.testing.assert_close(dv_dt, ref_dv_dt, rtol=0, atol=0, equal_nan=True)
                off = ~grid.contains(states) | states.isnan().any(-1)
                assert bool(values[off].isnan().all()) and not bool(values[~off].isnan().any())


def _brute_force_interpolate(grid: Grid, data: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
    """Multilinear interpolation of ``data (*shape, c)`` at one state, corner by corner."""
    cell, frac = [], []
    for d in range(grid.ndim):
        s = (float(state[d]) - grid.lo[d]) / grid.spacings[d]
        n_d = grid.shape[d]
        s = s % n_d if grid.is_periodic(d) else s
        i = min(max(math.floor(s), 0), n_d - (1 if grid.is_periodic(d) else 2))
        cell.append(i)
        frac.append(s - i)
    out = torch.zeros(data.shape[-1], dtype=data.dtype)
    for corner in range(2**grid.ndim):
        node, weight = [], 1.0
        for d in range(grid.ndim):
            up = (corner >> d) & 1
            node.append((cell[d] + up) % grid.shape[d])
            weight *= frac[d] if up else 1 - frac[d]
        out += weight * data[tuple(node)]
    return out


@pytest.mark.parametrize("grid", [Grid((0.5,), (2.0,), (6,)), GRID_2D, GRID_3D], ids=["1d", "2d", "3d_periodic"])
def test_stencil_gather_matches_a_per_state_loop_and_channels_are_independent(grid):
    g = torch.Generator().manual_seed(7)
    data = torch.randn(*grid.shape, 3, dtype=torch.float64, generator=g)
    states = _queries(grid, 60, seed=8)
    together = grid.interpolate(data, states)
    inside = grid.contains(states) & ~states.isnan().any(-1)
    for row in inside.nonzero().flatten().tolist():
        expected = _brute_force_interpolate(grid, data, states[row])
        assert torch.allclose(together[row], expected, atol=1e-12, rtol=0)
    assert bool(together[~inside].isnan().all())
    stencil = grid.stencil(states)
    for c in range(3):
        alone = grid.gather(data[..., c].reshape(-1, 1), stencil)[:, 0]
        torch.testing.assert_close(together[:, c], alone, rtol=0, atol=0, equal_nan=True)
    with pytest.raises(ValueError, match=r"rows must be"):
        grid.gather(data.reshape(-1), stencil)


def test_shared_stencil_follows_in_place_changes_and_the_grid():
    g = torch.Generator().manual_seed(9)
    first = GridValueFunction(GRID_2D, torch.randn(1, *GRID_2D.shape, generator=g), torch.zeros(1), "avoid_forever")
    second = GridValueFunction(GRID_2D, torch.randn(1, *GRID_2D.shape, generator=g), torch.zeros(1), "rclvf")
    other_grid = Grid((-2.0, -1.0), (2.0, 3.0), (9, 13))
    third = GridValueFunction(other_grid, torch.randn(1, *other_grid.shape, generator=g), torch.zeros(1), "rclvf")
    states = _random_states(GRID_2D, 50, seed=10)
    expected = [vf.value(states.clone(), 0.0) for vf in (second, third)]
    halved = first.value(states.clone().mul_(0.5), 0.0)
    for vf, want in zip((second, third), expected):  # same grid: the shared stencil; another grid: its own
        first.evaluate(states, 0.0)
        torch.testing.assert_close(vf.value(states, 0.0), want, rtol=0, atol=0, equal_nan=True)
    first.evaluate(states, 0.0)
    states.mul_(0.5)  # same tensor, new contents
    torch.testing.assert_close(first.value(states, 0.0), halved, rtol=0, atol=0, equal_nan=True)


def _smooth_frames(grid: Grid, times: torch.Tensor) -> torch.Tensor:
    """Frames of a non-polynomial function (so interpolation and differences are not exact), up to |V| ~ 30."""
    x = grid.states()
    return torch.stack([30 * torch.sin(1.3 * x[..., 0] + t) * torch.cos(0.7 * x[..., 1] - 2 * t) + 3 * x[..., -1]
                        for t in times])


@pytest.mark.parametrize("grid", [GRID_2D, GRID_3D], ids=["2d", "3d"])
def test_per_frame_gradients_answer_bit_for_bit_as_stored_ones(grid):
    """Gradients packed when a frame is read give the very numbers of gradients stored at construction, in any
    order of reads, and the cache keeps no more than ``frame_cache`` packed frames."""
    times = torch.linspace(-1.0, 0.0, 7, dtype=torch.float64)
    frames = _smooth_frames(grid, times)
    stored = GridValueFunction(grid, frames, times, "reach", storage=ValueStorage(gradients="stored"))
    lazy = GridValueFunction(grid, frames, times, "reach", storage=ValueStorage(gradients="per_frame", frame_cache=2))
    assert lazy.values.shape == frames.shape and lazy.pack_report["seconds"] == 0.0
    states = _random_states(grid, 300, seed=3)
    for t in (-0.95, 0.0, -0.5, -1.0, -0.13, -0.95):
        for a, b in zip(stored.evaluate(states, t), lazy.evaluate(states, t)):
            assert torch.equal(a.isnan(), b.isnan()) and torch.equal(a.nan_to_num(), b.nan_to_num())
        assert len(lazy._recent) <= 2
    for k in range(len(times)):
        assert torch.equal(stored.packed_at(k), lazy.packed_at(k))


def test_float32_storage_error_bounds_every_interpolated_value():
    """float32 node values differ from the float64 ones by at most ``storage_error`` (``max |V| 2**-24``), at the
    nodes and at any interpolated state and time; gradients are packed from the stored values."""
    times = torch.linspace(-1.0, 0.0, 5, dtype=torch.float64)
    frames = _smooth_frames(GRID_3D, times)
    full = GridValueFunction(GRID_3D, frames, times, "reach")
    lean = GridValueFunction(GRID_3D, frames, times, "reach", storage=ValueStorage(dtype="float32"))
    assert full.storage_error == 0.0 and lean.values.dtype == torch.float32 and lean.dtype == torch.float64
    assert lean.storage_error == pytest.approx(float(frames.abs().max()) * 2.0**-24)
    assert 0 < float((lean.values.double() - frames).abs().max()) <= lean.storage_error
    states = _random_states(GRID_3D, 2000, seed=5)
    for t in (-0.9, -0.37, 0.0):
        gap = (lean.value(states, t) - full.value(states, t)).abs()
        assert float(gap.max()) <= lean.storage_error
    rounded = GridValueFunction(GRID_3D, frames.float().double(), times, "reach")
    assert torch.equal(lean.packed_at(2), rounded.packed_at(2))


def test_value_storage_refuses_bad_settings():
    with pytest.raises(ValueError, match=r"ValueStorage\.dtype must be one of"):
        ValueStorage(dtype="float16")
    with pytest.raises(ValueError, match=r"ValueStorage\.gradients must be one of"):
        ValueStorage(gradients="never")
    with pytest.raises(ValueError, match=r"ValueStorage\.frame_cache"):
        ValueStorage(frame_cache=0)


def test_float32_storage_is_refused_beyond_the_error_the_margins_absorb():
    times = torch.linspace(-1.0, 0.0, 3, dtype=torch.float64)
    frames = _smooth_frames(GRID_2D, times)
    with pytest.raises(ValueError, match=r"off by up to .* more than storage.max_error=1e-07"):
        GridValueFunction(GRID_2D, frames, times, "reach", storage=ValueStorage(dtype="float32", max_error=1e-7))
    GridValueFunction(GRID_2D, frames, times, "reach", storage=ValueStorage(dtype="float64", max_error=1e-7))
