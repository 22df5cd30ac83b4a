"""A run folder's outputs as one unit: held by one run at a time, written together, checked together.

* :func:`output_lock`: a run holds ``<folder>/.neural-ras.lock`` (an ``fcntl`` lock, released by the
  kernel when its process ends, however it ends) from its first output to its last; a second run into the
  same folder meets it and is refused, the message naming the lock and the process that holds it.
* :class:`RunUnit`: a run's files are written into a fresh staging folder inside the output folder
  (``.run.<pid>-<token>.staging``), then moved into place together: the previous run's
  ``manifest.json`` is removed first, every file is moved, and the new ``manifest.json`` (the run's
  identity, a uuid, and the SHA-256 digest of every file) is moved in last. A run killed at any point
  leaves either the previous complete unit or a folder without a manifest, never a manifest whose files
  come from two runs. A dead writer's staging folders are removed by the next run (:func:`pid_alive`).
* :func:`read_manifest`: every reader of a run's files checks them against the manifest first (each file
  named is there, with the digest the run recorded) and refuses, naming the file, otherwise.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import re
import secrets
import shutil
import time
import uuid
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any

from neural_ras.io import pid_alive, write_json_atomic

MANIFEST = "manifest.json"
LOCK_FILE = ".neural-ras.lock"
MANIFEST_FORMAT = 1
_STAGING = re.compile(r"\.run\.(?P<pid>[0-9]{1,10})-[0-9a-f]{12}\.staging")


def file_digest(path: str | Path) -> str:
    """The SHA-256 digest of a file's bytes (hex)."""
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _holder(path: Path) -> str:
    """Who holds the lock file ``path``, as its holder wrote it (``pid N, neural-ras-ras since ...``)."""
    try:
        data = json.loads(path.read_text() or "{}")
    except (OSError, ValueError):
        return "another process"
    return f"pid {data.get('pid')}, {data.get('tool')} since {data.get('since')}"


@contextlib.contextmanager
def output_lock(folder: str | Path, tool: str) -> Iterator[Path]:
    """Hold ``<folder>/.neural-ras.lock`` for the block (module docstring); a ValueError naming the lock file
    and its holder when another live process holds it. Where ``fcntl`` is missing (Windows) nothing is
    locked."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not on POSIX
        yield Path(folder) / LOCK_FILE
        return
    path = Path(folder) / LOCK_FILE
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise ValueError(
                f"output_dir {folder} is in use by another run ({_holder(path)}): lock file {path}; wait for that "
                "run to end or choose another output_dir"
            ) from None
        since = time.strftime("%Y-%m-%d %H:%M:%S")
        os.ftruncate(fd, 0)
        os.write(fd, json.dumps({"pid": os.getpid(), "tool": tool, "since": since}).encode())
        try:
            yield path
        finally:
            os.ftruncate(fd, 0)
            fcntl.flock(fd, fcntl.LOCK_UN)
    finally:
        os.close(fd)


def remove_dead_staging(folder: str | Path) -> list[Path]:
    """Remove the staging folders in ``folder`` of runs whose process is gone; returns them."""
    removed = []
    with contextlib.suppress(OSError):
        for entry in os.scandir(folder):
            match = _STAGING.fullmatch(entry.name)
            if match and entry.is_dir(follow_symlinks=False) and not pid_alive(int(match.group("pid"))):
                shutil.rmtree(entry.path, ignore_errors=True)
                removed.append(Path(entry.path))
    return removed


class RunUnit:
    """The files of one run, staged and moved into ``folder`` together (module docstring).

    Use it as a context manager: write each output to :meth:`path`, and on a clean exit the unit is
    committed (:meth:`commit`); on an error the staging folder is removed and ``folder`` is unchanged.

    Attributes:
        folder: the output folder.
        run_id: the run's identity (a uuid4 hex), recorded in the manifest (and by the writer in its files).
        staging: the staging folder.
    """

    def __init__(self, folder: str | Path, run_id: str | None = None) -> None:
        self.folder = Path(folder)
        self.run_id = run_id or uuid.uuid4().hex
        remove_dead_staging(self.folder)
        self.staging = self.folder / f".run.{os.getpid()}-{secrets.token_hex(6)}.staging"
        self.staging.mkdir(parents=True)

    def path(self, name: str) -> Path:
        """Where the unit's file ``name`` (a path relative to the folder, e.g. ``.hydra/config.yaml``) is
        written before the commit."""
        path = self.staging / name
        path.parent.mkdir(parents=True, exist_ok=True)
        return path

    def _files(self) -> list[str]:
        return sorted(str(p.relative_to(self.staging)) for p in self.staging.rglob("*") if p.is_file())

    def commit(self) -> Path:
        """Move the staged files into the folder, the manifest last; returns the manifest's path."""
        names = self._files()
        manifest = {"format": MANIFEST_FORMAT, "run_id": self.run_id,
                    "written": time.strftime("%Y-%m-%d %H:%M:%S"),
                    "files": {name: file_digest(self.staging / name) for name in names}}
        write_json_atomic(self.staging / MANIFEST, manifest)
        (self.folder / MANIFEST).unlink(missing_ok=True)
        for name in names:
            target = self.folder / name
            target.parent.mkdir(parents=True, exist_ok=True)
            os.replace(self.staging / name, target)
        os.replace(self.staging / MANIFEST, self.folder / MANIFEST)
        self.discard()
        return self.folder / MANIFEST

    def discard(self) -> None:
        """Remove the staging folder."""
        shutil.rmtree(self.staging, ignore_errors=True)

    def __enter__(self) -> RunUnit:
        return self

    def __exit__(self, kind: type[BaseException] | None, err: BaseException | None, tb: TracebackType | None) -> None:
        if kind is None:
            self.commit()
        else:
            self.discard()


@dataclass(frozen=True)
class Manifest:
    """A complete run's manifest: its identity and each file's digest."""

    path: Path
    run_id: str
    files: Mapping[str, str]


def _parsed(path: Path, rerun: str) -> dict[str, Any]:
    """The manifest file's JSON (a ValueError naming the file when it is missing or not a manifest)."""
    if not path.is_file():
        raise ValueError(f"{path.parent} holds no complete run: {path.name} is missing (a run was stopped while "
                         f"writing its outputs, or they were written by an older version); {rerun}")
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise ValueError(f"{path} is not a run manifest ({err}); {rerun}") from err
    if not isinstance(data, dict) or data.get("format") != MANIFEST_FORMAT:
        raise ValueError(f"{path}: format is not {MANIFEST_FORMAT}; {rerun}")
    if not isinstance(data.get("run_id"), str) or not data["run_id"]:
        raise ValueError(f"{path}: run_id is missing or not a string; {rerun}")
    files = data.get("files")
    if not isinstance(files, dict) or not all(isinstance(v, str) for v in files.values()):
        raise ValueError(f"{path}: files must map each file to its SHA-256 digest; {rerun}")
    return data


def read_manifest(folder: str | Path, needed: Sequence[str], rerun: str = "run the tool again") -> Manifest:
    """The manifest of the complete run in ``folder``, with every file of ``needed`` checked against the
    digest it records; a ValueError names the file (and the manifest's field) otherwise. ``rerun`` says how
    to make the folder whole again."""
    path = Path(folder) / MANIFEST
    data = _parsed(path, rerun)
    files: dict[str, str] = data["files"]
    for name in needed:
        target = Path(folder) / name
        if name not in files:
            raise ValueError(f"{path}: files.{name} is missing (the manifest does not vouch for {target}); {rerun}")
        if not target.is_file():
            raise ValueError(f"{target} is missing, though {path} lists it; {rerun}")
        if file_digest(target) != files[name]:
            raise ValueError(f"{target} does not match its SHA-256 digest in {path} (files.{name}): it was changed "
                             f"after run {data['run_id']} wrote it, or comes from another run; {rerun}")
    return Manifest(path, data["run_id"], dict(files))
