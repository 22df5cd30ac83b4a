"""Crash-safe file output: write to a temporary file in the target folder, then rename.

A reader never sees a half-written file, and an existing file is replaced only once the new one is
complete (``os.replace`` is atomic on POSIX and Windows within one file system). Every JSON file the
tools write goes through :func:`write_json_atomic`, which writes strict JSON: non-finite floats
become ``null`` (:func:`json_ready`), so any JSON reader accepts the file.

The temporary file of ``<folder>/<name><suffix>`` is ``<folder>/.<name><suffix>.<pid>-<token><suffix>``
(``pid``: the writing process), created with the permissions a plain ``open()`` gives (``0o666`` less the
umask). A writer killed before its rename leaves that file behind; the next write of the same target, and
:func:`remove_dead_temps` for a whole folder, remove the ones whose writer is no longer alive at once
(:func:`pid_alive`), and those without a pid in their name (``tempfile.mkstemp``'s, an older version's)
once left untouched for :data:`STALE_TEMP_SECONDS` (a writer still filling its file keeps touching it).
A live writer's temporaries are never touched.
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
"""A temporary file without its writer's pid, not modified for this long, belongs to a killed writer."""
_TOKEN = r"(?:(?P<pid>[0-9]{1,10})-[0-9a-f]{12}|[A-Za-z0-9_]{6,32})"
"""A temporary's token: ``<pid>-<12 hex>`` (this module's), or ``tempfile.mkstemp``'s / an older version's."""


def pid_alive(pid: int) -> bool:
    """Whether process ``pid`` of this machine is running (a process of another user counts; pid 0 and
    negative pids never do)."""
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    except OverflowError:
        return False
    return True


def _temp_pattern(path: Path, suffix: str) -> re.Pattern[str]:
    """Names of the temporary files of ``path`` (module docstring)."""
    return re.compile(rf"\.{re.escape(path.name)}\.{_TOKEN}{re.escape(suffix)}")


def _dead(entry: os.DirEntry, match: re.Match[str], now: float, max_age: float) -> bool:
    """Whether the temporary ``entry`` belongs to a writer that is gone: its pid is not alive, or (no pid in
    its name) it was last modified more than ``max_age`` seconds ago."""
    if not entry.is_file(follow_symlinks=False):
        return False
    pid = match.group("pid")
    if pid is not None:
        return not pid_alive(int(pid))
    return now - entry.stat(follow_symlinks=False).st_mtime > max_age


def _remove_matching(folder: Path, pattern: re.Pattern[str], max_age: float) -> list[Path]:
    removed = []
    now = time.time()
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return removed
    for entry in entries:
        match = pattern.fullmatch(entry.name)
        if match is None:
            continue
        try:
            if _dead(entry, match, now, max_age):
                os.unlink(entry.path)
                removed.append(Path(entry.path))
        except FileNotFoundError:  # another writer renamed or removed it meanwhile
            continue
    return removed


def remove_stale_temps(path: str | Path, max_age: float = STALE_TEMP_SECONDS) -> list[Path]:
    """Remove the temporary files of target ``path`` whose writer is gone (module docstring: a pid that is
    not alive, or no pid and older than ``max_age`` seconds); returns the removed paths. Files of other
    targets and a live writer's temporaries are never touched."""
    path = Path(path)
    return _remove_matching(path.parent, _temp_pattern(path, path.suffix or ".tmp"), max_age)


def remove_dead_temps(folder: str | Path) -> list[Path]:
    """Remove the temporaries in ``folder`` of every target whose writer's pid is no longer alive (only this
    module's ``.<name>.<pid>-<token><suffix>`` names); returns the removed paths."""
    pattern = re.compile(r"\..+\.(?P<pid>[0-9]{1,10})-[0-9a-f]{12}(\.[A-Za-z0-9]+)?")
    return _remove_matching(Path(folder), pattern, math.inf)


def _create_temp(path: Path, suffix: str) -> Path:
    """A new empty temporary file beside ``path``, mode ``0o666`` less the umask (as ``open()`` makes it)."""
    for _ in range(100):
        tmp = path.parent / f".{path.name}.{os.getpid()}-{secrets.token_hex(6)}{suffix}"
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
    an OSError names ``label`` and the folder otherwise. The temporaries a dead writer left in it are removed
    (:func:`remove_dead_temps`)."""
    folder = Path(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
        probe = _create_temp(folder / "write_check", ".tmp")
        probe.unlink()
    except OSError as err:
        raise type(err)(f"{label} {folder} is not a writable folder: {err.strerror or err}") from err
    remove_dead_temps(folder)
    return folder


def check_creatable(folder: str | Path, label: str) -> Path:
    """Check that ``folder`` can be written, or created and written, without creating it (a run refused later
    leaves no empty folder): it is a writable folder, or its nearest existing ancestor is; an OSError names
    ``label`` and the folder otherwise."""
    folder = Path(folder)
    probe = folder
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    if not probe.is_dir():
        raise NotADirectoryError(f"{label} {folder} is not a writable folder: {probe} is not a folder")
    if not os.access(probe, os.W_OK | os.X_OK):
        raise PermissionError(f"{label} {folder} is not a writable folder: {probe} is not writable")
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
