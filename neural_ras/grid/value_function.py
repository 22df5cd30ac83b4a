"""Grid value functions: stored frames, precomputed gradients, interpolation, npz files.

A :class:`GridValueFunction` holds ``F`` frames ``values (F, *shape)`` at ascending value times
``times (F,)`` with ``times[-1] = 0`` (the paper's value time ``t <= 0``; a finite horizon ``T``
has ``times[0] = -T``). Stationary kinds (``avoid_forever``, ``rclvf``) have one frame and
``horizon = inf``. Signs: ``V <= 0`` is good for every kind.

Spatial gradients (second-order central differences; second-order one-sided at non-periodic edges;
wrapped on periodic dims) are interpolated multilinearly, like the values (NaN off the grid); they are
computed per frame when a query first reads it, or for every frame at construction, as the
:class:`~neural_ras.grid.storage.ValueStorage` says (the same numbers either way). Time is linear between frames;
``dV/dt`` is the difference quotient of the two neighbouring frames. A query at a value time outside
``[times[0], 0]`` (beyond :data:`TIME_TOL`), or at NaN, is a ValueError; a stationary value answers
every ``t <= 0``.
"""

from __future__ import annotations

import json
import math
from collections import OrderedDict
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

from neural_ras.domain import Grid, StencilCache
from neural_ras.grid.packing import FramePacker, pack_with_gradient
from neural_ras.grid.storage import DEFAULT_STORAGE, FLOAT32_ROUNDING, ValueStorage
from neural_ras.io import atomic_path, strict_json
from neural_ras.runtime import DEFAULT_RUNTIME, Runtime
from neural_ras.value import STATIONARY_KINDS, VALUE_KINDS

NPZ_KEYS = ("values", "times", "meta", "lo", "hi", "shape", "periodic_dims")
TIME_TOL = 1e-9
"""Value times this far outside ``[times[0], 0]`` count as round-off and are clamped."""


def _read_npz(path: Path) -> dict[str, np.ndarray]:
    """Every array of an npz file (no pickles), or a ValueError naming the file when it cannot be read."""
    try:
        with np.load(path, allow_pickle=False) as data:
            return {key: data[key] for key in data.files}
    except Exception as err:  # any failure to parse the bytes (empty, truncated, random, a pickle, a .npy) is bad input
        raise ValueError(
            f"{path} is not a readable value file ({type(err).__name__}: {err}); "
            "expected an npz written by neural-ras-grid"
        ) from err


def _check_finite(path: Path, key: str, array: np.ndarray) -> None:
    """A ValueError naming the file, the key and how many entries are not finite numbers (the format has no NaN
    or infinity: every node of a solved value holds a finite number, an R-CLVF's divergence capped)."""
    if array.dtype.kind not in "fiu":
        raise ValueError(f"{path}: {key} must be numbers, got dtype {array.dtype}")
    bad = int(np.size(array) - np.count_nonzero(np.isfinite(array)))
    if bad:
        raise ValueError(f"{path}: {key} holds {bad} of {np.size(array)} entries that are not finite numbers (NaN or "
                         "infinite; a neural-ras-grid value is finite at every node): a damaged or foreign file; "
                         "re-solve it with neural-ras-grid")


class GridValueFunction:
    """A value function on a grid, implementing :class:`neural_ras.value.ValueFunction`.

    Args:
        grid: the grid.
        values: ``(F, *grid.shape)`` node values.
        times: ``(F,)`` strictly ascending value times ending at 0.
        kind: one of :data:`neural_ras.value.VALUE_KINDS`.
        meta: solver metadata (JSON-serialisable; see :func:`neural_ras.grid.runs.run_meta`).
        dtype, device: what queries compute in (float64 by default).
        storage: how the frames are kept (:class:`~neural_ras.grid.storage.ValueStorage`: the stored node values'
            dtype, never wider than ``dtype``; gradients per frame or stored).
        runtime: the gradient packer's compile policy and cache folder (:class:`FramePacker`).

    Attributes:
        path: the file :meth:`load` read it from or :meth:`save` last wrote (None when only in memory).
        storage_error: the most a stored node value differs from the one given (0 unless stored in a smaller
            dtype than given: ``max |V| * 2**-24`` for float32).
        pack_report: how the gradients stored at construction were packed (``compiled``, ``compile_seconds``,
            ``seconds``; zeros with per-frame gradients, which are packed when read).
    """

    def __init__(
        self,
        grid: Grid,
        values: Tensor,
        times: Tensor,
        kind: str,
        meta: Mapping[str, Any] | None = None,
        dtype: torch.dtype = torch.float64,
        device: torch.device | str = "cpu",
        *,
        storage: ValueStorage = DEFAULT_STORAGE,
        runtime: Runtime = DEFAULT_RUNTIME,
    ) -> None:
        if kind not in VALUE_KINDS:
            raise ValueError(f"unknown value kind {kind!r}; expected one of {list(VALUE_KINDS)}")
        values = torch.as_tensor(values).to(dtype=dtype, device=device)
        times = torch.as_tensor(times).to(dtype=torch.float64, device="cpu")
        if values.ndim != grid.ndim + 1 or tuple(values.shape[1:]) != grid.shape:
            raise ValueError(f"values must be (F, *{grid.shape}), got {tuple(values.shape)}")
        if times.ndim != 1 or times.shape[0] != values.shape[0]:
            raise ValueError(f"times must be ({values.shape[0]},) to match values, got {tuple(times.shape)}")
        if abs(float(times[-1])) > 1e-9 or bool((times[1:] <= times[:-1]).any()):
            raise ValueError(f"times must ascend strictly and end at 0, got {times[0].item()} .. {times[-1].item()}")
        if kind in STATIONARY_KINDS and values.shape[0] != 1:
            raise ValueError(f"a {kind} value is stationary and has one frame, got {values.shape[0]}")
        self.grid = grid
        self.kind = kind
        self.meta: dict[str, Any] = dict(meta or {})
        self.path: Path | None = None
        self.times = times
        self._time_list = [float(t) for t in times]
        self.horizon = math.inf if kind in STATIONARY_KINDS else -self._time_list[0]
        self.storage = storage
        self._dtype = dtype
        self._runtime = runtime
        stored = storage.torch_dtype if storage.torch_dtype.itemsize < dtype.itemsize else dtype
        self.storage_error = 0.0 if stored == dtype else float(values.abs().max()) * FLOAT32_ROUNDING
        if self.storage_error > storage.max_error:
            raise ValueError(
                f"value {self.meta.get('name', kind)} reaches |V| = {float(values.abs().max()):g}: stored as "
                f"{storage.dtype} it would be off by up to {self.storage_error:.3g}, more than storage.max_error="
                f"{storage.max_error:g} the margins absorb; keep it in float64 (storage.dtype=float64) or raise "
                "storage.max_error")
        values = values.to(stored)
        self._recent: OrderedDict[int, Tensor] = OrderedDict()
        self._packer: FramePacker | None = None
        if storage.gradients == "stored":
            self._values = None
            self._packed, self.pack_report = pack_with_gradient(values.to(dtype), grid, runtime=runtime)
        else:
            self._values, self._packed = values, None
            self.pack_report = {"compiled": False, "compile_seconds": 0.0, "seconds": 0.0}

    # ---- data ---------------------------------------------------------------------------------

    @property
    def values(self) -> Tensor:
        """``(F, *shape)`` node values as stored (a view; float32 where :attr:`storage` says so)."""
        return self._values if self._packed is None else self._packed[..., 0]

    def packed_at(self, k: int) -> Tensor:
        """Frame ``k``'s node values (channel 0) and gradients (channels ``1 + d``), ``(*shape, 1 + n)`` in the
        compute dtype: stored, or packed now and kept among the :attr:`storage`'s ``frame_cache`` last read."""
        if self._packed is not None:
            return self._packed[k]
        packed = self._recent.get(k)
        if packed is not None:
            self._recent.move_to_end(k)
            return packed
        if self._packer is None:
            like = self._values[0].to(self._dtype)
            self._packer = FramePacker(self.grid, like, self._values.shape[0], self._runtime)
        packed = self._packer(self._values[k].to(self._dtype))
        self._recent[k] = packed
        while len(self._recent) > self.storage.frame_cache:
            self._recent.popitem(last=False)
        return packed

    @property
    def frame_times(self) -> list[float]:
        """The frames' value times as floats, ascending to 0."""
        return self._time_list

    @property
    def dtype(self) -> torch.dtype:
        """What queries compute in."""
        return self._dtype

    @property
    def device(self) -> torch.device:
        return (self._values if self._packed is None else self._packed).device

    def to(self, device: torch.device | str | None = None, dtype: torch.dtype | None = None) -> GridValueFunction:
        """A copy on another device / compute dtype (stored gradients are moved, not recomputed)."""
        out = object.__new__(GridValueFunction)
        out.__dict__.update(self.__dict__)
        out.meta = dict(self.meta)
        out._dtype = dtype or self._dtype
        device = device or self.device
        out._recent, out._packer = OrderedDict(), None
        if self._packed is not None:
            out._packed = self._packed.to(device=device, dtype=out._dtype)
        else:
            out._values = self._values.to(device=device)
        return out

    # ---- time lookup --------------------------------------------------------------------------

    def _check_time(self, t: float) -> float:
        """``t`` as a float if it is a value time of this function (module docstring), else a ValueError."""
        t = float(t)
        start = -math.inf if self.kind in STATIONARY_KINDS else self._time_list[0]
        if math.isnan(t) or t > TIME_TOL or t < start - TIME_TOL * max(1.0, -start):
            name = self.meta.get("name", self.kind)
            raise ValueError(
                f"value time t={t} is outside [{start:g}, 0] of {name} (value time t <= 0, terminal time 0)"
            )
        return t

    def bracket(self, t: float) -> tuple[int, int, float]:
        """Frames ``(k0, k1)`` around ``t`` (checked by :meth:`_check_time`, round-off clamped to
        ``[times[0], 0]``) and the weight of ``k1``."""
        t = self._check_time(t)
        times = self._time_list
        if len(times) == 1:
            return 0, 0, 0.0
        t = min(max(t, times[0]), times[-1])
        k1 = int(np.searchsorted(times, t, side="right"))
        k1 = min(max(k1, 1), len(times) - 1)
        k0 = k1 - 1
        return k0, k1, (t - times[k0]) / (times[k1] - times[k0])

    def packed_frame(self, t: float) -> Tensor:
        """Node values and gradients ``(*shape, 1 + n)`` at value time ``t`` (channel 0 ``V``, channel
        ``1 + d`` ``dV/dx_d``; linear between frames)."""
        k0, k1, w = self.bracket(t)
        if w == 0.0:
            return self.packed_at(k0)
        return (1 - w) * self.packed_at(k0) + w * self.packed_at(k1)

    def frame(self, t: float) -> Tensor:
        """Node values ``(*shape)`` at value time ``t`` in the compute dtype (linear between frames)."""
        k0, k1, w = self.bracket(t)
        values = self.values
        if w == 0.0:
            return values[k0].to(self._dtype)
        return (1 - w) * values[k0].to(self._dtype) + w * values[k1].to(self._dtype)

    def _check_states(self, states: Tensor) -> Tensor:
        if states.ndim != 2 or states.shape[-1] != self.grid.ndim:
            raise ValueError(f"states must be (N, {self.grid.ndim}), got {tuple(states.shape)}")
        return states.to(dtype=self.dtype, device=self.device)

    # ---- ValueFunction protocol ---------------------------------------------------------------

    def _interpolated(self, states: Tensor, frames: tuple[int, ...], stencils: StencilCache | None) -> list[Tensor]:
        """Packed ``[V, dV/dx]`` ``(N, 1 + n)`` of each frame in ``frames`` at ``states``, from one stencil (the
        caller's ``stencils`` cache's, when it passes one)."""
        states = self._check_states(states)
        if stencils is None:
            stencil = self.grid.stencil(states, self.dtype)
        else:
            stencil = stencils.stencil(self.grid, states, self.dtype)
        width = 1 + self.grid.ndim
        return [self.grid.gather(self.packed_at(k).reshape(self.grid.num_nodes, width), stencil) for k in frames]

    def value(self, states: Tensor, t: float, stencils: StencilCache | None = None) -> Tensor:
        """``V(x, t)``: ``(N, n)`` -> ``(N,)``; NaN off the grid (``stencils``: see :meth:`evaluate`)."""
        k0, k1, w = self.bracket(t)
        if w == 0.0:
            return self._interpolated(states, (k0,), stencils)[0][:, 0]
        p0, p1 = self._interpolated(states, (k0, k1), stencils)
        return (1 - w) * p0[:, 0] + w * p1[:, 0]

    def gradients(self, states: Tensor, t: float, stencils: StencilCache | None = None) -> tuple[Tensor, Tensor]:
        """``(dV/dx (N, n), dV/dt (N,))`` at value time ``t``; NaN rows off the grid."""
        _, grad, dv_dt = self.evaluate(states, t, stencils)
        return grad, dv_dt

    def evaluate(
        self, states: Tensor, t: float, stencils: StencilCache | None = None
    ) -> tuple[Tensor, Tensor, Tensor]:
        """``(V (N,), dV/dx (N, n), dV/dt (N,))`` at value time ``t``; NaN rows off the grid. Equal to
        :meth:`value` and :meth:`gradients`, at the cost of one stencil (the caller's ``stencils`` cache
        shares it with the other values on this grid queried at the same states) and one gather per frame
        (two frames for a time-dependent value, one for a stationary one)."""
        k0, k1, w = self.bracket(t)
        if k0 == k1:
            (p0,) = self._interpolated(states, (k0,), stencils)
            return p0[:, 0], p0[:, 1:], p0[:, 0] * 0.0  # dV/dt: 0, NaN off the grid
        p0, p1 = self._interpolated(states, (k0, k1), stencils)
        mixed = (1 - w) * p0 + w * p1  # channel 0 is what value() returns for w != 0
        values = p0[:, 0] if w == 0.0 else mixed[:, 0]
        dv_dt = (p1[:, 0] - p0[:, 0]) / (self._time_list[k1] - self._time_list[k0])
        return values, mixed[:, 1:], dv_dt

    # ---- files --------------------------------------------------------------------------------

    def save(self, path: str | Path) -> Path:
        """Write an npz (``values``, ``times``, ``axis_i``, ``meta`` JSON, ``lo``, ``hi``, ``shape``,
        ``periodic_dims``, ``kind``) through a temporary file renamed into place."""
        path = Path(path)
        arrays: dict[str, np.ndarray] = {
            "values": self.values.detach().to("cpu", torch.float64).numpy(),
            "times": self.times.numpy(),
            "meta": np.array(strict_json(self.meta)),
            "kind": np.array(self.kind),
            "lo": np.array(self.grid.lo),
            "hi": np.array(self.grid.hi),
            "shape": np.array(self.grid.shape, dtype=np.int64),
            "periodic_dims": np.array(self.grid.periodic_dims, dtype=np.int64),
        }
        for d in range(self.grid.ndim):
            arrays[f"axis_{d}"] = self.grid.axis(d).numpy()
        with atomic_path(path) as tmp, tmp.open("wb") as fh:
            np.savez(fh, **arrays)
        self.path = path
        return path

    @classmethod
    def load(
        cls, path: str | Path, dtype: torch.dtype = torch.float64, device: torch.device | str = "cpu",
        runtime: Runtime = DEFAULT_RUNTIME, storage: ValueStorage = DEFAULT_STORAGE,
    ) -> GridValueFunction:
        """Read a file written by :meth:`save`, kept as ``storage`` says. A missing file is a FileNotFoundError;
        an unreadable one (empty, truncated, not an npz), missing keys, inconsistent shapes or values and times
        that are not all finite (the format has no NaN) a ValueError naming the file."""
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"no value file {path}")
        data = _read_npz(path)
        missing = [k for k in NPZ_KEYS if k not in data]
        if missing:
            raise ValueError(f"{path} lacks keys {missing}; it has {sorted(data)} (expected a neural-ras-grid npz)")
        try:
            meta = json.loads(str(data["meta"]))
            kind = str(data["kind"]) if "kind" in data else meta.get("kind")
            grid = Grid(
                tuple(data["lo"].tolist()),
                tuple(data["hi"].tolist()),
                tuple(int(s) for s in data["shape"].tolist()),
                tuple(int(d) for d in data["periodic_dims"].tolist()),
            )
        except (ValueError, TypeError, AttributeError) as err:
            raise ValueError(f"{path}: unreadable meta or grid ({err}); expected a neural-ras-grid npz") from err
        if kind is None:
            raise ValueError(f"{path} names no value kind (no 'kind' key and no meta['kind'])")
        values, times = data["values"], data["times"]
        if values.ndim != grid.ndim + 1 or values.shape[1:] != grid.shape or values.shape[0] != times.shape[0]:
            raise ValueError(
                f"{path}: values {values.shape} do not match times {times.shape} and grid shape {grid.shape}"
            )
        _check_finite(path, "values", values)
        _check_finite(path, "times", times)
        for d in range(grid.ndim):
            key = f"axis_{d}"
            if key not in data:
                raise ValueError(f"{path} lacks key {key!r}")
            if data[key].shape != (grid.shape[d],) or not np.allclose(data[key], grid.axis(d).numpy()):
                raise ValueError(f"{path}: {key} does not match lo/hi/shape of dimension {d}")
        try:
            out = cls(grid, torch.from_numpy(values), torch.from_numpy(times), kind, meta, dtype, device,
                      storage=storage, runtime=runtime)
        except (ValueError, TypeError) as err:
            raise ValueError(f"{path}: {err}") from err
        out.path = path
        return out

    def __repr__(self) -> str:
        return (
            f"GridValueFunction(kind={self.kind!r}, frames={self.values.shape[0]}, grid={self.grid.shape}, "
            f"horizon={self.horizon})"
        )
