"""Crash-safe file output: write to a temporary file in the target folder, then rename.

A reader never sees a half-written file, and an existing file is replaced only once the new one is
complete (``os.replace`` is atomic on POSIX and Windows within one file system). Every JSON file the
tools write goes through :func:`write_json_atomic`, which writes strict JSON: non-finite floats
become ``null`` (:func:`json_ready`), so any JSON reader accepts the file.

The temporary file of ``<folder>/<name><suffix>`` is ``<folder>/.<name><suffix>.<token><suffix>``,
created with the permissions a plain ``open()`` gives (``0o666`` less the umask). A writer killed
before its rename leaves that file behind; the next write of the same target removes the ones left
untouched for :data:`STALE_TEMP_SECONDS` (a writer still filling its file keeps touching it).
"""

from __future__ import annotations

import json
import math
import os
import re
import secrets
import time
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

STALE_TEMP_SECONDS = 600.0
"""A temporary file of a target not modified for this long belongs to a killed writer."""


def _temp_pattern(path: Path, suffix: str) -> re.Pattern[str]:
    """Names of the temporary files of ``path``: this module's tokens and ``tempfile.mkstemp``'s."""
    return re.compile(rf"\.{re.escape(path.name)}\.[A-Za-z0-9_]{{6,32}}{re.escape(suffix)}")


def remove_stale_temps(path: str | Path, max_age: float = STALE_TEMP_SECONDS) -> list[Path]:
    """Remove the temporary files of target ``path`` (see the module docstring) last modified more than
    ``max_age`` seconds ago; returns the removed paths. Files of other targets are never touched."""
    path = Path(path)
    pattern = _temp_pattern(path, path.suffix or ".tmp")
    removed = []
    now = time.time()
    try:
        entries = list(os.scandir(path.parent))
    except OSError:
        return removed
    for entry in entries:
        if not pattern.fullmatch(entry.name):
            continue
        try:
            if entry.is_file(follow_symlinks=False) and now - entry.stat(follow_symlinks=False).st_mtime > max_age:
                os.unlink(entry.path)
                removed.append(Path(entry.path))
        except FileNotFoundError:  # another writer renamed or removed it meanwhile
            continue
    return removed


def _create_temp(path: Path, suffix: str) -> Path:
    """A new empty temporary file beside ``path``, mode ``0o666`` less the umask (as ``open()`` makes it)."""
    for _ in range(100):
        tmp = path.parent / f".{path.name}.{secrets.token_hex(6)}{suffix}"
        try:
            os.close(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))
        except FileExistsError:
            continue
        return tmp
    raise FileExistsError(f"could not create a temporary file beside {path}")


@contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success rename it to ``path``, on error remove it.

    Stale temporary files of the same target left by a killed writer are removed first."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_temps(path)
    tmp_path = _create_temp(path, path.suffix or ".tmp")
    try:
        yield tmp_path
        os.replace(tmp_path, path)
    finally:
        tmp_path.unlink(missing_ok=True)


def check_writable(folder: str | Path, label: str) -> Path:
    """Create ``folder`` if needed and check a file can be created in it (before any long computation);
    an OSError names ``label`` and the folder otherwise."""
    folder = Path(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
        probe = _create_temp(folder / "write_check", ".tmp")
        probe.unlink()
    except OSError as err:
        raise type(err)(f"{label} {folder} is not a writable folder: {err.strerror or err}") from err
    return folder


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


def strict_json(data: Any, indent: int | None = None) -> str:
    """``data`` as strict JSON text (through :func:`json_ready`: no ``NaN`` or ``Infinity``)."""
    return json.dumps(json_ready(data), indent=indent, allow_nan=False)


def write_json_atomic(path: str | Path, data: Any) -> None:
    """Write ``data`` as indented strict JSON (through :func:`json_ready`) via a temporary file."""
    text = strict_json(data, indent=2) + "\n"
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def save_npz_atomic(path: str | Path, **arrays: Any) -> None:
    """``np.savez_compressed`` through a temporary file (the ``.npz`` suffix is kept)."""
    with atomic_path(path) as tmp, tmp.open("wb") as fh:
        np.savez_compressed(fh, **arrays)
