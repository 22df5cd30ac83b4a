"""The floating-point dtypes settings may name, and the one lookup of a name."""

from __future__ import annotations

import torch

DTYPES: dict[str, torch.dtype] = {"float64": torch.float64, "float32": torch.float32}


def torch_dtype(name: str) -> torch.dtype:
    """``"float64"`` -> ``torch.float64``; a ValueError lists the names otherwise."""
    if name not in DTYPES:
        raise ValueError(f"unknown dtype {name!r}; expected one of {list(DTYPES)}")
    return DTYPES[name]


def dtype_name(dtype: torch.dtype | str) -> str:
    """The settings name of a torch dtype (a valid name passes through)."""
    if isinstance(dtype, str):
        torch_dtype(dtype)
        return dtype
    names = {v: k for k, v in DTYPES.items()}
    if dtype not in names:
        raise ValueError(f"dtype {dtype} not supported; expected one of {list(DTYPES)}")
    return names[dtype]
