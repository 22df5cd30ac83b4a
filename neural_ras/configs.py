"""The shipped Hydra configs: where they live, and config nodes as plain Python containers."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any


def config_dir() -> Path:
    """The shipped Hydra config directory (``conf/`` in the source tree, ``neural_ras/conf`` installed)."""
    from importlib.resources import files

    return Path(str(files("neural_ras.conf")))


def to_plain(cfg: Any) -> Any:
    """OmegaConf containers -> plain dicts and lists, resolved; other mappings become dicts; anything
    else passes through."""
    from omegaconf import DictConfig, ListConfig, OmegaConf

    if isinstance(cfg, (DictConfig, ListConfig)):
        return OmegaConf.to_container(cfg, resolve=True)
    if isinstance(cfg, Mapping):
        return dict(cfg)
    return cfg
