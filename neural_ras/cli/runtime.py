"""The runtime a command-line tool runs the library on (:func:`build_runtime`): its intra-op threads, chosen
from the cores other processes leave free when ``runtime.threads`` is null, its compile policy and a
persistent compile cache folder.

torch's default is one intra-op thread per core. On a machine whose cores other processes keep busy,
every OpenMP barrier then waits for a descheduled thread (BENCHMARKS.md, "Compilation and threads"), so a tool takes the
free cores only for work large enough to split (:data:`PARALLEL_WORK` grid nodes or candidate states),
one thread otherwise or when no core is free. The count is chosen once, when the tool starts, and holds
for the whole process: the library never chooses one.

A core is free when no other process is running on it: the cores this process may use
(``os.sched_getaffinity``) minus the other processes' load. That load is the larger of their CPU use on
those cores over a short window (Linux' ``/proc/stat``, :func:`busy_cores`: what runs now, where the
1-minute load average still counts, for a minute, a process that has just ended) and the tasks running right
now besides this one (``/proc/loadavg``, the least of a few samples). Where ``/proc/stat`` is not there,
the load average less this process's own use of the CPU since the previous estimate (or since this module
was imported) stands for the CPU use.

The memory limit is ``runtime.memory_limit`` when given, else the memory the machine has available when the
tool starts (Linux' ``MemAvailable`` in ``/proc/meminfo``, else ``os.sysconf``'s available pages; no limit where
neither says): a run whose estimate exceeds it is refused before it allocates (:mod:`neural_ras.budgets`).

The compile cache is ``TORCHINDUCTOR_CACHE_DIR`` when the user sets it, else ``runtime.cache_dir``, else
``$NEURAL_RAS_CACHE/inductor``, ``$XDG_CACHE_HOME/neural_ras/inductor`` or ``~/.cache/neural_ras/inductor``
(not inductor's default under the temporary folder, which a reboot clears), so a second run on the same
machine starts warm; the tool points inductor at it by setting ``TORCHINDUCTOR_CACHE_DIR`` for its process.
"""

from __future__ import annotations

import os
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from neural_ras.runtime import Runtime

PARALLEL_WORK = 50_000
"""Work (grid nodes, candidate states) below this runs on one intra-op thread when ``runtime.threads`` is
null: each operation's tensors are too small to split."""

_last_sample = (time.monotonic(), time.process_time())
_own_use = 0.0


def usable_cores() -> int:
    """The cores this process may run on (its affinity mask; ``os.cpu_count()`` where there is none)."""
    if hasattr(os, "sched_getaffinity"):
        return max(1, len(os.sched_getaffinity(0)))
    return max(1, os.cpu_count() or 1)


def _own_cpu_use() -> float:
    """This process's average CPU use (cores) since the previous call, or since import; over a window under
    1 s the previous estimate is kept."""
    global _last_sample, _own_use
    now, cpu = time.monotonic(), time.process_time()
    wall = now - _last_sample[0]
    if wall >= 1.0:
        _own_use = max(0.0, (cpu - _last_sample[1]) / wall)
        _last_sample = (now, cpu)
    return _own_use


def running_now(samples: int = 3, pause: float = 0.01) -> int | None:
    """Tasks running now besides the caller: the least of ``samples`` readings of ``/proc/loadavg`` (None
    where there is none)."""
    counts = []
    for k in range(samples):
        try:
            field = Path("/proc/loadavg").read_text().split()[3]
        except (OSError, IndexError):
            return None
        counts.append(int(field.split("/")[0]) - 1)
        if k < samples - 1:
            time.sleep(pause)
    return max(0, min(counts))


def _usable_cpu_ticks() -> tuple[int, int] | None:
    """(busy, all) CPU ticks so far, summed over the cores this process may run on (``/proc/stat``'s per-core
    lines; idle and iowait are not busy); None where there is no ``/proc/stat``."""
    usable = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None
    busy = total = 0
    try:
        lines = Path("/proc/stat").read_text().splitlines()
    except OSError:
        return None
    for line in lines:
        name, *fields = line.split()
        if not (name.startswith("cpu") and name[3:].isdigit()) or (usable is not None and int(name[3:]) not in usable):
            continue
        ticks = [int(f) for f in fields[:8]]
        total += sum(ticks)
        busy += sum(ticks) - ticks[3] - ticks[4]
    return (busy, total) if total else None


def busy_cores(window: float = 0.3) -> float | None:
    """Cores' worth of CPU that other processes use on this process's cores, measured over ``window``
    seconds (the busy share of ``/proc/stat``'s ticks times the cores, less this process's own use); None
    where ``/proc/stat`` is not there."""
    before, cpu = _usable_cpu_ticks(), time.process_time()
    start = time.monotonic()
    time.sleep(window)
    after, wall = _usable_cpu_ticks(), time.monotonic() - start
    if before is None or after is None or after[1] <= before[1]:
        return None
    cores = usable_cores()
    used = (after[0] - before[0]) / (after[1] - before[1]) * cores
    return max(0.0, used - (time.process_time() - cpu) / wall)


def free_cores() -> int:
    """Usable cores not kept busy by other processes (at least 1): ``round(cores - others)`` with ``others``
    the larger of their CPU use now (:func:`busy_cores`; where it is unknown, the load average less this
    process's own use) and the tasks running now."""
    cores = usable_cores()
    used = busy_cores()
    if used is None:
        try:
            load = os.getloadavg()[0]
        except (AttributeError, OSError):
            load = 0.0
        used = load - _own_cpu_use()
    others = max(0.0, used, float(running_now() or 0))
    return max(1, min(cores, round(cores - others)))


def choose_threads(requested: int | None, *, work: int, parallel_work: int) -> int:
    """``requested`` when given; else 1 for ``work`` below ``parallel_work`` (elements per operation, too
    few to split), else :func:`free_cores`."""
    if requested is not None:
        return int(requested)
    if work < parallel_work:
        return 1
    return free_cores()


def default_cache_dir() -> Path:
    """``$NEURAL_RAS_CACHE/inductor``, ``$XDG_CACHE_HOME/neural_ras/inductor`` or ``~/.cache/neural_ras/inductor``."""
    if os.environ.get("NEURAL_RAS_CACHE"):
        return Path(os.environ["NEURAL_RAS_CACHE"]) / "inductor"
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "neural_ras" / "inductor"


def available_memory() -> int | None:
    """The bytes of memory available now (``MemAvailable`` of ``/proc/meminfo``, else ``os.sysconf``'s available
    pages times the page size); None where neither is known."""
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return int(os.sysconf("SC_AVPHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
    except (AttributeError, OSError, ValueError):
        return None


def build_runtime(node: Mapping[str, Any], work: int | None) -> Runtime:
    """The process's runtime from a tool's ``runtime`` config node (``threads``, ``compile``, ``cache_dir``,
    ``memory_limit``): ``threads`` null chooses from the free cores for ``work`` (:func:`choose_threads`; None:
    leave torch's count); the cache folder as the module docstring says, which inductor is pointed at (the
    process's ``TORCHINDUCTOR_CACHE_DIR``); ``memory_limit`` null: :func:`available_memory`."""
    requested = node.get("threads")
    threads = requested if requested is not None or work is None else choose_threads(None, work=work,
                                                                                      parallel_work=PARALLEL_WORK)
    cache = os.environ.get("TORCHINDUCTOR_CACHE_DIR") or node.get("cache_dir") or str(default_cache_dir())
    limit = node.get("memory_limit")
    runtime = Runtime(threads=threads, compile=node["compile"], cache_dir=str(cache),
                      memory_limit=available_memory() if limit is None else limit)
    os.environ["TORCHINDUCTOR_CACHE_DIR"] = runtime.cache_dir
    return runtime
