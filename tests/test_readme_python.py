"""The README's Python: the user-defined system of "Defining a system" goes from its definition to a certified
RAS set as written (on a coarser grid, so the test takes seconds), and the front-door example names only what
the front door lends."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import neural_ras as nr

README = Path(__file__).resolve().parents[1] / "README.md"


def _python_blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)


def test_the_defined_system_runs_to_a_certified_set(tmp_path):
    block = next(b for b in _python_blocks() if "class Pendulum" in b)
    assert '"shape": [51, 51]' in block
    code = block.replace('"shape": [51, 51]', '"shape": [31, 31]')
    done = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=300,
                          env={"MPLBACKEND": "Agg", "PATH": "/usr/bin:/bin"})
    assert done.returncode == 0, done.stderr[-3000:]
    certified = int(done.stdout.split()[0])
    assert certified > 0 and "0 failures in 14000" in done.stdout
    assert (tmp_path / "pendulum_ras.png").stat().st_size > 0


def test_the_readme_uses_only_names_the_front_door_lends():
    used = {m for block in _python_blocks() for m in re.findall(r"\bnr\.([A-Za-z_]+)", block)}
    assert used and used <= set(nr.FRONT_DOOR), used - set(nr.FRONT_DOOR)
