"""How the library's work runs on this machine, as opposed to what it computes: intra-op threads, the
compile policy, the compile cache folder and the memory a run may take (:class:`Runtime`).

The library takes a runtime and never picks one: it reads no load average and sets no environment
variable, and a call runs the same whatever else the machine is doing. Results never depend on a
runtime (compiled and eager grid stages give the same bits), so a runtime is not part of any value's
fingerprint. The command-line tools build one per process (``cli/runtime.py``: a thread count from
the cores other processes leave free, a persistent cache folder, the memory available when it starts).
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from dataclasses import asdict, dataclass
from typing import Any

import torch

from neural_ras.validation import check_number


@dataclass(frozen=True)
class Runtime:
    """Where and how the work runs.

    Attributes:
        threads: torch intra-op threads while the library's work runs inside :meth:`in_effect` (a grid solve
            does so itself; the previous count is restored after it); None leaves torch's count as it is.
        compile: the grid stages' and gradient packers' compile policy: ``True``, ``False`` or ``"auto"``
            (compile where the modelled time saved exceeds the compile time, :mod:`neural_ras.grid.compilation`).
        cache_dir: the folder of inductor's compile cache and of the index of graphs compiled there; None:
            inductor's own (``TORCHINDUCTOR_CACHE_DIR``, else its default under the temporary folder).
        memory_limit: the bytes a tool's run may take: a run whose estimate (:mod:`neural_ras.budgets`)
            exceeds it is refused before it allocates; None: no bound.
    """

    threads: int | None = None
    compile: bool | str = "auto"
    cache_dir: str | None = None
    memory_limit: int | None = None

    def __post_init__(self) -> None:
        check_number("runtime.threads", self.threads, minimum=1, integer=True, allow_none=True)
        if not (isinstance(self.compile, bool) or self.compile == "auto"):
            raise ValueError(f"runtime.compile must be true, false or 'auto', got {self.compile!r}")
        if self.cache_dir is not None and not (isinstance(self.cache_dir, str) and self.cache_dir):
            raise ValueError(f"runtime.cache_dir must be a folder path or null, got {self.cache_dir!r}")
        check_number("runtime.memory_limit", self.memory_limit, minimum=1, integer=True, allow_none=True)

    @contextlib.contextmanager
    def in_effect(self) -> Iterator[int]:
        """Run the block on :attr:`threads` intra-op threads (torch's count when None); yields the count."""
        if self.threads is None:
            yield torch.get_num_threads()
            return
        previous = torch.get_num_threads()
        torch.set_num_threads(self.threads)
        try:
            yield self.threads
        finally:
            torch.set_num_threads(previous)

    def to_json(self) -> dict[str, Any]:
        """The runtime as a JSON-ready dict."""
        return asdict(self)


DEFAULT_RUNTIME = Runtime()
"""The runtime of a call that names none: torch's threads, ``compile="auto"``, inductor's own cache folder."""
