"""When compiling pays back, and how: the cost model behind ``compile="auto"``, the persistent inductor cache
and the inductor options of a one-shot compile.

A solve compiles its step (and a value function its gradient packer) only when the modelled eager time of the
work ahead exceeds the compile time plus the compiled time of the same work (:func:`pays_back`). The eager
and compiled costs per step are modelled from the scheme, the TVD-RK order, the grid's dimension and node
count (:func:`step_costs`), the compile time from the scheme and dimension, whether this process has loaded
the compiler yet and whether this machine compiled the same graph before (:func:`compile_seconds`): compiled
graphs are listed in :data:`INDEX_NAME` beside inductor's own cache (with the seconds their compiles took),
so a warm cache is known before anything is traced. The constants were measured on a 2-core Xeon at a load
average of 5-6 (BENCHMARKS.md, "Compilation and threads"); eager and compile times scale alike with the
machine, so their ratios carry over. The model, not a timing, decides, so a run's decisions depend only on
its settings, the process and the cache.

The inductor cache lives where the run's :class:`~neural_ras.runtime.Runtime` says (:func:`cache_folder`);
the command-line tools point it at ``~/.cache/neural_ras/inductor`` (``cli/runtime.py``), not inductor's
default under the temporary folder, which a reboot clears, so a second run on the same machine starts warm.
"""

from __future__ import annotations

import contextlib
import getpass
import hashlib
import json
import math
import os
import re
import sys
import tempfile
import time
import types
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from neural_ras.io import write_json_atomic
from neural_ras.runtime import Runtime

INDEX_NAME = "neural_ras_compiles.json"
"""The file in the inductor cache folder that lists the graphs compiled there and their compile seconds."""

EAGER_STAGE_DIM_S: dict[str, tuple[float, float]] = {
    "upwind1": (0.5e-3, 75e-9),
    "eno2": (1.1e-3, 190e-9),
    "weno3": (2.3e-3, 300e-9),
    "weno5": (4.0e-3, 840e-9),
}
"""Eager cost of one TVD-RK stage per grid dimension: ``(fixed seconds, seconds per node)`` by scheme."""
COMPILED_STAGE_S = (0.5e-3, 12e-9)
"""Compiled cost of one stage: fixed seconds (call and guards) and seconds per node and grid dimension."""
SCHEME_WEIGHT: dict[str, float] = {"upwind1": 0.3, "eno2": 0.5, "weno3": 0.6, "weno5": 1.0}
"""The size of a scheme's share of the stage graph, relative to WENO5's."""
COMPILE_S: dict[str, tuple[float, float]] = {"cold": (15.0, 30.0), "warm": (3.0, 3.0)}
"""Seconds to compile a stage, ``base + per_dimension * ndim * SCHEME_WEIGHT``, with an empty and a warm cache
(plus ``IMPORT_S`` for the first compile of a process)."""
IMPORT_S = 10.0
"""Seconds of importing and setting up dynamo and inductor, paid by the first compile of a process."""
PACK_NODE_S = (25e-9, 5e-9)
"""Gradient packer, per node, frame and channel: eager and compiled seconds."""
PACK_COMPILE_S: dict[str, float] = {"cold": 10.0, "warm": 1.0}
"""Seconds to compile the gradient packer with an empty and a warm cache (plus ``IMPORT_S`` when first)."""


@dataclass(frozen=True)
class CompileCosts:
    """Modelled or measured costs of one unit of work (a step, a frame) and of compiling it.

    Attributes:
        eager_s: seconds per unit without compilation.
        compiled_s: seconds per unit once compiled.
        compile_s: seconds to compile (with the cache as it is).
        cache: ``"warm"`` when this machine compiled the same graph before, else ``"cold"``.
    """

    eager_s: float
    compiled_s: float
    compile_s: float
    cache: str

    def to_json(self) -> dict[str, Any]:
        return {"eager_s": self.eager_s, "compiled_s": self.compiled_s, "compile_s": self.compile_s,
                "cache": self.cache}


def pays_back(costs: CompileCosts, units: float) -> bool:
    """Whether compiling, then running ``units`` compiled, takes less time than ``units`` eager units."""
    return costs.compile_s + units * costs.compiled_s < units * costs.eager_s


def break_even(costs: CompileCosts) -> float:
    """The number of units from which compiling pays back (inf when compiled units are not faster)."""
    saving = costs.eager_s - costs.compiled_s
    return costs.compile_s / saving if saving > 0 else math.inf


def step_costs(scheme: str, order: int, ndim: int, nodes: int) -> tuple[float, float]:
    """Modelled ``(eager, compiled)`` seconds of one TVD-RK step of ``order`` stages."""
    fixed, per_node = EAGER_STAGE_DIM_S[scheme]
    eager = order * ndim * (fixed + per_node * nodes)
    compiled = order * (COMPILED_STAGE_S[0] + COMPILED_STAGE_S[1] * ndim * nodes)
    return eager, compiled


def import_seconds() -> float:
    """``IMPORT_S`` until this process has loaded inductor's compiler, then 0."""
    return 0.0 if "torch._inductor.compile_fx" in sys.modules else IMPORT_S


def compile_seconds(scheme: str, ndim: int, cache: str) -> float:
    """Modelled seconds to compile the stage of ``scheme`` on ``ndim`` dimensions now (``cache``: cold or warm)."""
    base, per_dim = COMPILE_S[cache]
    return import_seconds() + base + per_dim * ndim * SCHEME_WEIGHT[scheme]


def pack_costs(nodes: int, channels: int) -> tuple[float, float]:
    """Modelled ``(eager, compiled)`` seconds to pack one frame of ``nodes`` values into ``channels``."""
    return PACK_NODE_S[0] * nodes * channels, PACK_NODE_S[1] * nodes * channels + COMPILED_STAGE_S[0]


def pack_compile_seconds(cache: str) -> float:
    """Modelled seconds to compile the gradient packer now (``cache``: cold or warm)."""
    return import_seconds() + PACK_COMPILE_S[cache]


def fresh_function(fn: Callable[..., Any]) -> Callable[..., Any]:
    """A copy of ``fn`` with its own code object, so that torch.compile's per-code-object cache (and its
    recompilation limit) is not shared between functions built for different grids or dynamics."""
    return types.FunctionType(fn.__code__.replace(), fn.__globals__, fn.__name__, fn.__defaults__, fn.__closure__)


def graph_key(*parts: Any) -> str:
    """A stable key of a compiled graph: the torch version and ``parts`` (their ``repr``)."""
    text = repr((torch.__version__, *parts))
    return hashlib.sha256(text.encode()).hexdigest()[:20]


# ---- the persistent cache ----------------------------------------------------------------------


def cache_folder(runtime: Runtime) -> Path:
    """Where inductor caches what this runtime compiles, and where :data:`INDEX_NAME` lists it:
    ``runtime.cache_dir``, else ``TORCHINDUCTOR_CACHE_DIR``, else inductor's default folder
    ``<temporary folder>/torchinductor_<user>`` (read, never set; written out here because importing
    inductor to ask it costs over a second, paid by every process that only decides not to compile)."""
    if runtime.cache_dir is not None:
        return Path(runtime.cache_dir)
    if os.environ.get("TORCHINDUCTOR_CACHE_DIR"):
        return Path(os.environ["TORCHINDUCTOR_CACHE_DIR"])
    user = re.sub(r'[\\/:*?"<>|]', "_", getpass.getuser())
    return Path(tempfile.gettempdir()) / f"torchinductor_{user}"


def _read_index(runtime: Runtime) -> dict[str, dict[str, float]]:
    """The index of compiled graphs (key -> the seconds of its cold and warm compiles); {} when unreadable."""
    path = cache_folder(runtime) / INDEX_NAME
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


def cache_state(key: str, runtime: Runtime) -> str:
    """``"warm"`` when graph ``key`` was compiled into the runtime's cache folder before, else ``"cold"``."""
    return "warm" if key in _read_index(runtime) else "cold"


def record_compile(key: str, seconds: float, cache: str, runtime: Runtime) -> None:
    """Remember that graph ``key`` is in the cache, with the seconds of this (``cache``: cold or warm) compile."""
    index = _read_index(runtime)
    entry = index.setdefault(key, {})
    entry[f"{cache}_s"] = round(float(seconds), 3)
    with contextlib.suppress(OSError):
        write_json_atomic(cache_folder(runtime) / INDEX_NAME, index)


@contextlib.contextmanager
def one_shot_inductor(runtime: Runtime) -> Iterator[None]:
    """Inductor options for compiling one graph in a short-lived process, for the duration of the block.

    ``compile_threads = 1``: one C++ kernel gains nothing from a pool of compile workers, which cost a
    Python start each; ``cpp.vec_isa_ok = True`` when torch's own kernels already run with AVX2 or AVX-512
    (skips inductor's test build of the vector headers and the dlopen probe in a child process, about
    half of a cold compile and 4 s of a warm one); ``cpp.dynamic_threads = True``: the kernels read the
    thread count when they run instead of baking in the count of the compiling process. Options the user
    set through the environment are kept. A runtime with its own ``cache_dir`` compiles into that folder
    (inductor's :func:`~torch._inductor.runtime.cache_dir_utils.temporary_cache_dir`, which restores the
    previous folder after the block).
    """
    import torch._inductor.config as config
    from torch._inductor.runtime.cache_dir_utils import temporary_cache_dir

    options: dict[str, Any] = {"cpp.dynamic_threads": True}
    if "TORCHINDUCTOR_COMPILE_THREADS" not in os.environ:
        options["compile_threads"] = 1
    if config.cpp.vec_isa_ok is None and torch.backends.cpu.get_cpu_capability() in ("AVX2", "AVX512"):
        options["cpp.vec_isa_ok"] = True
    own = runtime.cache_dir is not None and os.environ.get("TORCHINDUCTOR_CACHE_DIR") != runtime.cache_dir
    with config.patch(options), temporary_cache_dir(runtime.cache_dir) if own else contextlib.nullcontext():
        yield


@dataclass(frozen=True)
class Compiled:
    """What :func:`compile_graph` did: the compiled function (None when compiling failed, with the ``error``),
    the seconds it took (the first run included) and the cache state it met."""

    fn: Callable[..., Any] | None
    seconds: float
    cache: str
    error: Exception | None = None


def compile_graph(key: str, build: Callable[[], Callable[..., Any]], example: Sequence[Any],
                  runtime: Runtime) -> Compiled:
    """Compile graph ``key`` for torch's current thread count: ``build()`` gives the ``torch.compile``d function,
    run once on ``example`` (no two arguments aliased where later calls have none) under
    :func:`one_shot_inductor`; a success is recorded in the cache index (:func:`record_compile`), a failure of
    any kind (no compiler, an unsupported op) is returned for the caller to fall back to eager."""
    cache = cache_state(key, runtime)
    start = time.perf_counter()
    try:
        with one_shot_inductor(runtime):
            fn = build()
            fn(*example)
    except Exception as err:  # any backend failure: the caller's eager path serves
        return Compiled(None, time.perf_counter() - start, cache, err)
    seconds = time.perf_counter() - start
    record_compile(key, seconds, cache, runtime)
    return Compiled(fn, seconds, cache)
