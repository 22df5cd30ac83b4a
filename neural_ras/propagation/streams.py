"""Counter-based random numbers of Algorithm 1: a hash of ``(seed, initial-state key, step, stream)``.

The key of a trajectory is a hash of its initial state's bits (:func:`state_keys`), so a state's
trajectory does not depend on which other states share the batch: batched == per-state.
"""

from __future__ import annotations

import torch
from torch import Tensor


def hash_uniform(seed: int, keys: Tensor, step: int, stream: int, dtype: torch.dtype) -> Tensor:
    """Counter-based uniform(0, 1) numbers (splitmix64 of the counters): ``keys (N,)`` int64 -> ``(N,)``."""
    mask64 = (1 << 64) - 1

    def signed(c: int) -> int:
        c &= mask64
        return c - (1 << 64) if c >= 1 << 63 else c

    def shr(z: Tensor, k: int) -> Tensor:
        return (z >> k) & ((1 << (64 - k)) - 1)

    z = keys.to(torch.int64) * signed(0x9E3779B97F4A7C15) + signed(
        seed * 0xD1B54A32D192ED03 + step * 0xABC98388FB8FAC03 + stream * 0x8CB92BA72F3D8DD7
    )
    z = (z ^ shr(z, 30)) * signed(0xBF58476D1CE4E5B9)
    z = (z ^ shr(z, 27)) * signed(0x94D049BB133111EB)
    z = z ^ shr(z, 31)
    return (shr(z, 11).to(dtype) + 0.5) * 2.0**-53


def state_keys(states: Tensor) -> Tensor:
    """An int64 key per state ``(N, n)`` -> ``(N,)`` from the bits of its float64 coordinates: the
    random stream of a trajectory, so equal initial states get equal streams in any batch."""
    bits = states.to(torch.float64).contiguous().view(torch.int64)
    key = torch.zeros(states.shape[0], dtype=torch.int64, device=states.device)
    for d in range(states.shape[1]):
        key = (key ^ bits[:, d]) * -7046029254386353131 + 1442695040888963407
    return key
