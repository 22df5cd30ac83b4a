"""Training run folders: checkpoints, the run's config, and the value functions they hold.

A ``neural-ras-train`` run folder holds the resolved ``config.yaml`` and ``checkpoints/{best,last}.ckpt``
(plus logs and metrics); a *runs folder* holds one run per value name, ``<runs>/<name>/``, as
``neural-ras-train value=paper`` (or ``value=robust``) writes it. Everything here rebuilds value functions from
those files alone, and every bad file raises :class:`RunInputError` (a ValueError) naming it and what was expected.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf

from neural_ras.neural.checkpoints import check_checkpoint_name, load_checkpoint
from neural_ras.neural.module import ValueFunctionModule
from neural_ras.neural.value_function import NeuralValueFunction
from neural_ras.problem import Problem


class RunInputError(ValueError):
    """A run folder, its config or checkpoint, or a grid-values file is missing, unreadable or mismatched."""


def find_checkpoint(run_dir: str | Path, which: str = "best") -> Path:
    """``run_dir/checkpoints/<which>.ckpt`` (``which``: ``best``, falling back to ``last``, or ``last``),
    with a clear error."""
    which = check_checkpoint_name(which)
    ckpt_dir = Path(run_dir) / "checkpoints"
    names = [f"{which}.ckpt"] + ([] if which == "last" else ["last.ckpt"])
    for name in names:
        if (ckpt_dir / name).is_file():
            return ckpt_dir / name
    found = sorted(p.name for p in ckpt_dir.glob("*.ckpt")) if ckpt_dir.is_dir() else []
    raise FileNotFoundError(f"no checkpoint {names} in {ckpt_dir}; found {found}")


def load_value_function(
    run_dir: str | Path, which: str = "best", device: torch.device | str = "cpu", chunk_size: int = 65536
) -> NeuralValueFunction:
    """Rebuild a trained value function from a run folder alone (``config.yaml`` + a checkpoint).

    Raises:
        FileNotFoundError: the folder, its ``config.yaml`` or its checkpoint is missing.
        ValueError: the checkpoint is unreadable (truncated, not a checkpoint, holding other objects than
            tensors and plain data: :func:`~neural_ras.neural.checkpoints.load_checkpoint`) or does not
            match the config (other problem, value or network).
    """
    run_dir = Path(run_dir)
    config_path = run_dir / "config.yaml"
    if not config_path.is_file():
        raise FileNotFoundError(f"{run_dir} has no config.yaml (is it a neural-ras-train run folder?)")
    cfg = OmegaConf.to_container(OmegaConf.load(config_path), resolve=False)
    ckpt_path = find_checkpoint(run_dir, which)
    ckpt = load_checkpoint(ckpt_path)
    hp = ckpt["hyper_parameters"]
    expected = {
        "value": cfg.get("value"),
        "problem.name": (cfg.get("problem") or {}).get("name"),
        "model": cfg.get("model"),
    }
    actual = {"value": hp.get("value"), "problem.name": (hp.get("problem") or {}).get("name"), "model": hp.get("model")}
    bad = [k for k in expected if expected[k] is not None and expected[k] != actual[k]]
    if bad:
        raise ValueError(
            f"checkpoint {ckpt_path} does not match {config_path}: "
            + ", ".join(f"{k}: config {expected[k]!r} vs checkpoint {actual[k]!r}" for k in bad)
        )
    module = ValueFunctionModule(**hp)
    try:
        module.load_state_dict(ckpt["state_dict"])
    except RuntimeError as err:
        raise ValueError(f"checkpoint {ckpt_path} weights do not fit the configured network: {err}") from err
    module.eval()
    return NeuralValueFunction(module.net, module.spec, device=device, chunk_size=chunk_size)


def load_run_config(run_dir: str | Path) -> DictConfig:
    """``run_dir/config.yaml`` of a ``neural-ras-train`` run, checked for ``problem`` and ``value``."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise RunInputError(f"run folder {run_dir} does not exist (expected a neural-ras-train run folder)")
    path = run_dir / "config.yaml"
    if not path.is_file():
        raise RunInputError(f"{path} is missing: expected the resolved config.yaml that neural-ras-train writes")
    try:
        cfg = OmegaConf.load(path)
    except Exception as err:
        raise RunInputError(f"{path} is unreadable (truncated or not YAML): {err}") from err
    if not isinstance(cfg, DictConfig):
        raise RunInputError(f"{path} is not a mapping: expected a neural-ras-train run config")
    missing = [k for k in ("problem", "value", "value_settings") if k not in cfg]
    if missing:
        raise RunInputError(f"{path} lacks {missing}: expected a neural-ras-train run config")
    if cfg.value in ("paper", "robust", "all"):  # "all": the value set's name before value=paper
        raise RunInputError(f"{path} is the parent of a value={cfg.value} run; pass one of its value subfolders")
    try:
        problem = Problem.from_config(cfg.problem)
    except (ValueError, TypeError, KeyError) as err:
        raise RunInputError(f"{path}: its problem section is invalid: {err}") from err
    names = problem.all_value_names()
    if cfg.value not in names:
        raise RunInputError(f"{path}: value {cfg.value!r} is not one of problem {problem.name!r}'s {names}")
    return cfg


def load_run(run_dir: str | Path, which: str = "best", device: str = "cpu") -> tuple[DictConfig, NeuralValueFunction]:
    """The run's config and its :class:`NeuralValueFunction` (:class:`RunInputError` on bad files)."""
    check_checkpoint_name(which)
    cfg = load_run_config(run_dir)
    try:
        find_checkpoint(run_dir, which)
        vf = load_value_function(run_dir, which, device=device)
    except (FileNotFoundError, ValueError) as err:
        raise RunInputError(f"{err} (expected checkpoints/{which}.ckpt written by neural-ras-train)") from err
    return cfg, vf


def load_value_run(
    run_dir: str | Path, problem: Problem, name: str, which: str = "best", device: str = "cpu"
) -> NeuralValueFunction:
    """The network of ``run_dir`` (:func:`load_run`), checked to be value ``name`` of ``problem``
    (:class:`RunInputError` naming the folder, its value and problem otherwise)."""
    cfg, vf = load_run(run_dir, which, device)
    if str(cfg.value) != name or str(cfg.problem.name) != problem.name:
        raise RunInputError(f"{run_dir} holds value {cfg.value!r} of problem {cfg.problem.name!r}, "
                            f"expected {name!r} of {problem.name!r}")
    return vf


def load_neural_values(
    problem: Problem, runs_dir: str | Path | None, which: str = "best", *, names: Sequence[str], device: str = "cpu"
) -> dict[str, NeuralValueFunction]:
    """``<runs_dir>/<name>`` for every value of ``names`` (e.g. a mode's ``value_names()``), each checked to be
    that value of that problem (:class:`RunInputError` naming the folder otherwise)."""
    check_checkpoint_name(which)
    if runs_dir is None:
        raise RunInputError("source=neural needs runs=<folder> holding one neural-ras-train run per value name")
    runs_dir = Path(runs_dir)
    if not runs_dir.is_dir():
        raise RunInputError(f"runs folder {runs_dir} does not exist (expected <runs>/<value name>/ training runs)")
    missing = [name for name in names if not (runs_dir / name).is_dir()]
    if missing:
        found = sorted(p.name for p in runs_dir.iterdir() if p.is_dir())
        chained = any(problem.check_value_name(name).chained for name in names)
        raise RunInputError(
            f"{runs_dir} lacks runs {missing} (found {found}); train them with "
            f"neural-ras-train problem={problem.name} value={'robust' if chained else 'paper'} "
            f"output_dir={runs_dir}"
        )
    out: dict[str, NeuralValueFunction] = {}
    for name in names:
        vf = load_value_run(runs_dir / name, problem, name, which, device)
        cap = vf.meta.get("divergence_cap", math.inf)
        if vf.kind == "rclvf" and cap is None:
            raise RunInputError(
                f"{runs_dir / name}: the R-CLVF was trained without value_settings.divergence_cap; "
                "Algorithm 1 needs it to tell D_gamma apart (retrain with a cap)"
            )
        out[name] = vf
    return out
