"""Composing the shipped training config in tests, as `neural-ras-train` would, the small cart
problem the training tests train on, and a callback that stops a run as a kill would."""

from __future__ import annotations

from typing import Any

from hydra import compose, initialize_config_dir
from lightning.pytorch.callbacks import Callback
from omegaconf import DictConfig

from neural_ras.configs import config_dir


def compose_train(overrides: list[str]) -> DictConfig:
    """``conf/train.yaml`` with command-line style overrides."""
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
