"""Composing the shipped training config in tests, as `neural-ras-train` would, the small cart
problem the training tests train on, a callback that stops a run as a kill would, and stand-in values
for the chained experiments to be chained to."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
from hydra import compose, initialize_config_dir
from lightning.pytorch.callbacks import Callback
from omegaconf import DictConfig

from neural_ras.configs import config_dir
from neural_ras.domain import Grid
from neural_ras.grid.value_function import GridValueFunction
from neural_ras.ground_truth import value_fingerprint
from neural_ras.problem import Problem
from neural_ras.workflows.config_store import register


def compose_train(overrides: list[str]) -> DictConfig:
    """``conf/train.yaml`` with command-line style overrides (its schemas registered first, as
    ``neural-ras-train`` does)."""
    register()
    with initialize_config_dir(str(config_dir()), version_base="1.3"):
        return compose("train", overrides=overrides)


def cart_config(name: str, shape: int, **extra: Any) -> dict[str, Any]:
    """The cart ``x' = x + u`` (``|u| <= 1``) reaching ``|x| <= 0.5`` within 1 s, then stabilizing to 0,
    as a problem config named ``name`` on ``shape`` grid nodes over ``[-2, 2]`` (``extra`` added)."""
    return {
        "name": name,
        "dynamics": {"system": "cart1d", "params": {"control_bound": 1.0}},
        "targets": [{"type": "ball", "center": [0.0], "radius": 0.5}],
        "reach_times": [0.0, 1.0],
        "poi": [0.0],
        "gamma": 0.5,
        "hat_gamma": 0.3,
        **extra,
        "grid": {"lo": [-2.0], "hi": [2.0], "shape": [shape]},
    }


class StopAt(Callback):
    """Ends training after ``step`` optimiser steps (a stand-in for a killed run; a config names it as
    ``{"_target_": "train_configs.StopAt", "step": k}``)."""

    def __init__(self, step: int) -> None:
        self.step = step

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        if trainer.global_step >= self.step:
            trainer.should_stop = True


def stand_in_dependencies(folder: Path, problem: Problem) -> Path:
    """Stand-ins for the values robust mode's chained values are chained to (a chained run's target is
    another value function), written to ``folder``: ``||x||`` as the R-CLVF (``a = 0``) and ``||x|| - 0.5``
    as ``finish`` and every ``chain_i``, on a 21-node-per-dim grid of the problem's domain."""
    base = problem.grid
    grid = Grid(base.lo, base.hi, tuple(21 for _ in base.shape), base.periodic_dims)
    radius = torch.linalg.vector_norm(grid.states(torch.float64), dim=-1)
    meta = {"problem": problem.name}

    def stamp(name: str) -> dict:  # what it stands in for: the problem's value of that name (on any grid)
        return {**meta, "name": name, "fingerprint": value_fingerprint(problem, name, None)}

    rclvf_meta = {**stamp("rclvf"), "a": 0.0, "gamma": problem.gamma, "divergence_cap": 10.0}
    GridValueFunction(grid, radius.unsqueeze(0), torch.zeros(1), "rclvf", rclvf_meta).save(folder / "rclvf.npz")
    times = torch.tensor([-10.0, 0.0])
    frames = (radius - 0.5).expand(2, *grid.shape)
    for name in ["finish", *(f"chain_{i}" for i in range(2, problem.num_targets + 1))]:
        GridValueFunction(grid, frames, times, "reach_avoid", stamp(name)).save(folder / f"{name}.npz")
    return folder
