"""Counter-based random numbers of Algorithm 1: a hash of ``(seed, initial-state key, step, stream)``.

The key of a trajectory is a hash of its initial state's bits (:func:`state_keys`), so a state's
trajectory does not depend on which other states share the batch: batched == per-state.
"""

from __future__ import annotations

import torch
from torch import Tensor

_MASK64 = (1 << 64) - 1


def _signed(c: int) -> int:
    """A Python integer's low 64 bits as a signed int64 constant."""
    c &= _MASK64
    return c - (1 << 64) if c >= 1 << 63 else c


def _shr(z: Tensor, k: int) -> Tensor:
    """Logical right shift of int64 ``z`` by ``k`` bits."""
    return (z >> k) & ((1 << (64 - k)) - 1)


def _splitmix(keys: Tensor, offset: int) -> Tensor:
    """splitmix64's finaliser of ``keys * golden + offset`` (int64, wrapping)."""
    z = keys.to(torch.int64) * _signed(0x9E3779B97F4A7C15) + _signed(offset)
    z = (z ^ _shr(z, 30)) * _signed(0xBF58476D1CE4E5B9)
    z = (z ^ _shr(z, 27)) * _signed(0x94D049BB133111EB)
    return z ^ _shr(z, 31)


def hash_uniform(seed: int, keys: Tensor, step: int, stream: int, dtype: torch.dtype) -> Tensor:
    """Counter-based uniform(0, 1) numbers (splitmix64 of the counters): ``keys (N,)`` int64 -> ``(N,)``."""
    z = _splitmix(keys, seed * 0xD1B54A32D192ED03 + step * 0xABC98388FB8FAC03 + stream * 0x8CB92BA72F3D8DD7)
    return (_shr(z, 11).to(dtype) + 0.5) * 2.0**-53


def draw_keys(keys: Tensor, draw: int) -> Tensor:
    """The random-stream keys of control draw ``draw`` of the rows with keys ``keys`` ``(N,)``: the keys
    themselves for draw 0 (Algorithm 1's one draw), an independent hash of ``(key, draw)`` otherwise."""
    if draw == 0:
        return keys
    return _splitmix(keys, draw * 0xE7037ED1A0B428DB + 0x8EBC6AF09C88C6E3)


def state_keys(states: Tensor) -> Tensor:
    """An int64 key per state ``(N, n)`` -> ``(N,)`` from the bits of its float64 coordinates: the
    random stream of a trajectory, so equal initial states get equal streams in any batch."""
    bits = states.to(torch.float64).contiguous().view(torch.int64)
    key = torch.zeros(states.shape[0], dtype=torch.int64, device=states.device)
    for d in range(states.shape[1]):
        key = (key ^ bits[:, d]) * -7046029254386353131 + 1442695040888963407
    return key
