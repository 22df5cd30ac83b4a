"""Crash-safe file output: write to a temporary file in the target folder, then rename.

A reader never sees a half-written file, and an existing file is replaced only once the new one is
complete (``os.replace`` is atomic on POSIX and Windows within one file system). Every JSON file the
tools write goes through :func:`write_json_atomic`, which writes strict JSON: non-finite floats
become ``null`` (:func:`json_ready`), so any JSON reader accepts the file.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np


@contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success rename it to ``path``, on error remove it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=path.suffix or ".tmp", dir=path.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        os.replace(tmp_path, path)
    finally:
        tmp_path.unlink(missing_ok=True)


def json_ready(obj: Any) -> Any:
    """``obj`` as plain JSON data: mappings, lists and tuples recursively, NumPy scalars and arrays as
    Python numbers and lists, paths as strings, and NaN / infinite floats as None."""
    if isinstance(obj, Mapping):
        return {str(k): json_ready(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_ready(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return json_ready(obj.tolist())
    if isinstance(obj, np.generic):
        return json_ready(obj.item())
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if obj is None or isinstance(obj, (str, int, float, bool)):
        return obj
    raise TypeError(f"{type(obj).__name__} is not JSON serialisable")


def write_json_atomic(path: str | Path, data: Any) -> None:
    """Write ``data`` as indented strict JSON (through :func:`json_ready`) via a temporary file."""
    text = json.dumps(json_ready(data), indent=2, allow_nan=False) + "\n"
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def save_npz_atomic(path: str | Path, **arrays: Any) -> None:
    """``np.savez_compressed`` through a temporary file (the ``.npz`` suffix is kept)."""
    with atomic_path(path) as tmp, tmp.open("wb") as fh:
        np.savez_compressed(fh, **arrays)
