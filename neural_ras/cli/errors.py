"""Exit codes and one-line errors, the same for every tool (:func:`run_tool`).

* 0: success;
* 1: a failed gate or check (``neural-ras-verify``'s gates) or a diverged training;
* 2: bad input: a bad option or override (Hydra's own composition errors included), a missing,
  unreadable or mismatched file, an output folder that cannot be written. One line on stderr,
  ``neural-ras-<tool>: error: <message naming the file or key and what was expected>``;
* 3: an internal error (a bug): the traceback, then one line.

``HYDRA_FULL_ERROR=1`` adds the full traceback to every error (the exit code stays).
"""

from __future__ import annotations

import functools
import os
import sys
import traceback
from collections.abc import Callable
from typing import Any

from hydra.errors import HydraException
from omegaconf.errors import OmegaConfBaseException

EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT, EXIT_INTERNAL = 0, 1, 2, 3
BAD_INPUT: tuple[type[BaseException], ...] = (ValueError, OSError, EOFError, OmegaConfBaseException, HydraException)
"""What bad input raises: the library's checks (ValueError, FileNotFoundError, ...), unwritable folders,
and Hydra's and OmegaConf's errors about overrides and configs."""


def one_line(err: BaseException) -> str:
    """``err``'s message on one line, with the message of an OmegaConf error that caused it (Hydra's
    override errors keep the reason there)."""
    parts = [str(err)]
    cause = err.__cause__
    if isinstance(cause, OmegaConfBaseException) and str(cause) not in parts[0]:
        parts.append(f"({cause})")
    text = " ".join(parts)
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    return "; ".join([line.removesuffix(".") for line in lines[:-1]] + lines[-1:]) or type(err).__name__


_TASK_ERRORS: list[BaseException] = []
"""The error a :func:`hydra_task` raised, kept for :func:`run_hydra_tool`."""


def hydra_task(task: Callable[[Any], None]) -> Callable[[Any], None]:
    """A ``@hydra.main`` task (decorate it under ``@hydra.main``) whose error is kept for :func:`run_hydra_tool`
    instead of raised into Hydra, which would print ``Error executing job with overrides: [...]`` on stderr
    before the tool's one line."""

    @functools.wraps(task)
    def kept(cfg: Any) -> None:
        try:
            task(cfg)
        except Exception as err:
            _TASK_ERRORS.append(err)

    return kept


def run_hydra_tool(
    tool: str, task: Callable[[], None], failures: tuple[type[BaseException], ...] = ()
) -> None:
    """:func:`run_tool` of a ``@hydra.main`` ``task`` of ``neural-ras-<name>`` (its function under
    :func:`hydra_task`): its renamed keys and foreign config groups are refused before Hydra composes (naming
    the new ones or the tool's groups), a renamed key in a config file is named with what replaces it, and
    the config schemas are registered first
    (:mod:`neural_ras.workflows.config_store`)."""
    from neural_ras.workflows.config_store import check_groups, check_renamed, register, renamed_key_in

    def body() -> None:
        name = tool.removeprefix("neural-ras-")
        check_renamed(name, sys.argv[1:])
        check_groups(name, sys.argv[1:])
        register()
        _TASK_ERRORS.clear()
        try:
            task()
        except (OmegaConfBaseException, HydraException) as err:
            hint = renamed_key_in(name, one_line(err))
            if hint is None:
                raise
            raise ValueError(f"{one_line(err)}; {hint}") from err
        if _TASK_ERRORS:
            raise _TASK_ERRORS.pop()

    run_tool(tool, body, failures=failures)


def run_tool(
    tool: str, body: Callable[[], int | None], failures: tuple[type[BaseException], ...] = ()
) -> None:
    """Run a tool's ``body`` and exit with its code (module docstring): ``body``'s return value (None is
    0), 1 for ``failures`` (e.g. a diverged training), 2 for :data:`BAD_INPUT`, 3 for anything else.

    Hydra's ``@hydra.main`` functions may be ``body``: ``HYDRA_FULL_ERROR`` is set while it runs, so
    Hydra hands every error (an override it cannot apply included) to this function instead of
    printing it and exiting 1 itself."""
    full = os.environ.get("HYDRA_FULL_ERROR") == "1"
    saved = os.environ.get("HYDRA_FULL_ERROR")
    os.environ["HYDRA_FULL_ERROR"] = "1"
    try:
        code = body() or EXIT_OK
    except (SystemExit, KeyboardInterrupt):
        raise
    except Exception as err:
        code = EXIT_FAILED if isinstance(err, failures) else EXIT_BAD_INPUT if isinstance(err, BAD_INPUT) else None
        if full or code is None:
            traceback.print_exc()
        kind = "error" if code is not None else "internal error (please report it)"
        print(f"{tool}: {kind}: {one_line(err)}", file=sys.stderr)
        code = EXIT_INTERNAL if code is None else code
    finally:
        if saved is None:
            os.environ.pop("HYDRA_FULL_ERROR", None)
        else:
            os.environ["HYDRA_FULL_ERROR"] = saved
    sys.exit(code)
