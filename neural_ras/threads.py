"""Intra-op thread counts from the cores that are free, and a block that runs with one.

torch's default is one intra-op thread per core. On a machine whose cores other processes keep busy,
every OpenMP barrier then waits for a descheduled thread: on 2 cores with one other busy process,
Algorithm 1 on the paper's double integrator took 21 s on 2 threads against about 2 s on one
(BENCHMARKS.md, "Threads"). :func:`choose_threads` therefore takes all free cores only for work large
enough to split, and one thread otherwise or when no core is free.

A core is free when no other process is running on it: the cores this process may use
(``os.sched_getaffinity``) minus the other processes' load. That load is the larger of the 1-minute
load average (``os.getloadavg``) less this process's own use of the CPU since the previous estimate
(or since this module was imported), and the tasks running right now besides this one (Linux'
``/proc/loadavg``, the least of a few samples: the load average lags a process that just started).
"""

from __future__ import annotations

import contextlib
import os
import time
from collections.abc import Iterator
from pathlib import Path

import torch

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


def free_cores() -> int:
    """Usable cores not kept busy by other processes (at least 1): ``round(cores - others)`` with ``others``
    the larger of the load average less this process's own use and the tasks running now."""
    cores = usable_cores()
    try:
        load = os.getloadavg()[0]
    except (AttributeError, OSError):
        load = 0.0
    others = max(0.0, load - _own_cpu_use(), float(running_now() or 0))
    return max(1, min(cores, round(cores - others)))


def choose_threads(requested: int | None, *, work: int, parallel_work: int) -> int:
    """``requested`` when given; else 1 for ``work`` below ``parallel_work`` (elements per operation, too
    few to split), else :func:`free_cores`."""
    if requested is not None:
        return int(requested)
    if work < parallel_work:
        return 1
    return free_cores()


@contextlib.contextmanager
def intra_op_threads(count: int) -> Iterator[int]:
    """Run the block with ``count`` torch intra-op threads; the previous count is restored after it."""
    previous = torch.get_num_threads()
    torch.set_num_threads(count)
    try:
        yield count
    finally:
        torch.set_num_threads(previous)
