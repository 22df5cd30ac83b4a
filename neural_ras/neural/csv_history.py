"""The CSV training log of a run folder across resumes: one file per segment, joined by the reader.

Lightning's ``CSVLogger`` deletes an existing ``metrics.csv`` in its folder, so a resumed run writes
its own segment instead: the first run of a folder logs to ``csv/metrics.csv``, and each resume from a
checkpoint at step ``s`` to ``csv/resume_<k>_step_<s>/metrics.csv`` (``k`` counts the resumes).
:func:`read_history` joins them in order: a segment starting at step ``s`` replaces the rows of the
earlier ones from step ``s`` on (the steps a killed run logged after its last checkpoint), so the
result is the history of the run as it continued.
"""

from __future__ import annotations

import csv
import re
from pathlib import Path

SEGMENT = re.compile(r"resume_(\d+)_step_(\d+)")


def _segments(csv_dir: Path) -> list[tuple[int, int, Path]]:
    """``(k, start step, metrics.csv)`` of every resume segment, in the order they were written."""
    found = []
    for folder in csv_dir.glob("resume_*"):
        match = SEGMENT.fullmatch(folder.name)
        if match and (folder / "metrics.csv").is_file():
            found.append((int(match[1]), int(match[2]), folder / "metrics.csv"))
    return sorted(found)


def segment_version(run_dir: str | Path, step: int, name: str = "csv") -> str:
    """The ``CSVLogger`` version of a run resumed at ``step`` in ``run_dir`` (logger name ``name``):
    ``""`` (``csv/metrics.csv``) when the folder has no CSV log yet, else a new ``resume_<k>_step_<step>``."""
    csv_dir = Path(run_dir) / name
    if not (csv_dir / "metrics.csv").is_file():
        return ""
    taken = [k for k, _, _ in _segments(csv_dir)]
    count = max(taken, default=0) + 1
    while (csv_dir / f"resume_{count}_step_{step}").exists():
        count += 1
    return f"resume_{count}_step_{step}"


def read_history(run_dir: str | Path, name: str = "csv") -> list[dict[str, str]]:
    """Every logged row of a run folder, its segments joined (module docstring); rows as ``csv.DictReader``
    gives them, ordered as logged."""
    csv_dir = Path(run_dir) / name
    rows: list[dict[str, str]] = []
    base = csv_dir / "metrics.csv"
    if base.is_file():
        with base.open(newline="") as fh:
            rows = list(csv.DictReader(fh))
    for _, start, path in _segments(csv_dir):
        rows = [r for r in rows if int(r["step"]) < start]
        with path.open(newline="") as fh:
            rows += list(csv.DictReader(fh))
    return rows
