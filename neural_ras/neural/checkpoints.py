"""Opening training checkpoints without running their code, and checking a resume against its run.

A checkpoint is a pickle, and unpickling arbitrary objects runs arbitrary code, so every checkpoint the
project opens goes through :func:`load_checkpoint` (``torch.load(..., weights_only=True)``: tensors and
plain containers only; ``trainer.fit`` gets ``weights_only=True`` as well). The checkpoints
``neural-ras-train`` writes hold nothing else (the hyperparameters are plain dicts, the callback and
scheduler states plain numbers and strings), so no extra type needs allowing.

:func:`check_resume` compares a resume's network settings with the checkpoint's and with the run
folder's ``config.yaml`` before anything is written, so a resume with a wrong override fails without
touching the run.
"""

from __future__ import annotations

import pickle
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from omegaconf import OmegaConf

RUN_SECTIONS = ("problem", "value", "model", "value_settings", "sampler", "optim", "loss")
"""The config sections a checkpoint's hyperparameters hold (what defines the network and its training)."""
CHECKPOINT_NAMES = ("best", "last")


def check_checkpoint_name(which: Any) -> str:
    """``which`` if it names a checkpoint a run folder holds (``best`` or ``last``), else a ValueError."""
    if which not in CHECKPOINT_NAMES:
        raise ValueError(f"checkpoint must be one of {list(CHECKPOINT_NAMES)}, got {which!r}")
    return str(which)


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """A checkpoint's contents, read with ``weights_only=True``; a ValueError names the file when it is
    unreadable, holds other objects than tensors and plain data (refused unread), or is not a dict."""
    path = Path(path)
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as err:
        raise ValueError(
            f"checkpoint {path} holds objects other than tensors and plain data; it was refused without being "
            f"unpickled (opening it could run code): {str(err).splitlines()[0]}"
        ) from err
    except Exception as err:  # any other failure to parse the bytes: truncated, empty, not a checkpoint
        raise ValueError(f"checkpoint {path} is unreadable (truncated or not a checkpoint): {err}") from err
    if not isinstance(ckpt, dict) or "state_dict" not in ckpt or "hyper_parameters" not in ckpt:
        raise ValueError(f"checkpoint {path} lacks state_dict/hyper_parameters; not a neural-ras-train checkpoint")
    return ckpt


def _differences(label: str, actual: Mapping[str, Any], expected: Mapping[str, Any]) -> list[str]:
    """``"<section>: <label> X, this run Y"`` for every :data:`RUN_SECTIONS` entry that differs."""
    return [
        f"{key}: {label} {actual.get(key)!r}, this run {expected.get(key)!r}"
        for key in RUN_SECTIONS
        if actual.get(key) != expected.get(key)
    ]


def check_resume(ckpt_path: str | Path, hparams: Mapping[str, Any], module: torch.nn.Module, run_dir: Path) -> int:
    """Check that the run about to resume from ``ckpt_path`` is the checkpoint's run; returns its step.

    Args:
        ckpt_path: the checkpoint to resume from.
        hparams: the hyperparameters the resumed module saves (``problem``, ``value``, ``model``, ...).
        module: the freshly built module; the checkpoint's weights must load into it.
        run_dir: the run folder; its ``config.yaml``, when there is one, must agree as well.

    Raises:
        ValueError: naming every differing section, before anything is written.
    """
    ckpt = load_checkpoint(ckpt_path)
    problems = _differences(f"checkpoint {ckpt_path}", ckpt["hyper_parameters"], hparams)
    config = run_dir / "config.yaml"
    if config.is_file():
        saved = OmegaConf.to_container(OmegaConf.load(config), resolve=True)
        problems += _differences(f"{config}", saved, hparams)
    if not problems:
        try:
            module.load_state_dict(ckpt["state_dict"])
        except RuntimeError as err:
            problems.append(f"the weights of {ckpt_path} do not fit the configured network: {err}")
    if problems:
        raise ValueError(
            "a resume must continue the same run (only trainer.* and the like may change); nothing was written: "
            + "; ".join(problems)
        )
    return int(ckpt.get("global_step", 0))
