"""Composing the shipped training config in tests, as `neural-ras-train` would."""

from __future__ import annotations

from hydra import compose, initialize_config_dir
from omegaconf import DictConfig

from neural_ras.configs import config_dir


def compose_train(overrides: list[str]) -> DictConfig:
    """``conf/train.yaml`` with command-line style overrides."""
    with initialize_config_dir(str(config_dir()), version_base="1.3"):
        return compose("train", overrides=overrides)
