"""The shipped Hydra configs: where they live, the resolver their output paths use, and config nodes as
plain Python containers.

Output paths name a part by ``${file_name:${problem.name},problem.name}``: the resolver returns the name
when it is a plain file name and otherwise fails naming the key, so a name such as ``../../escape``
stops Hydra before it creates any folder (:func:`neural_ras.validation.check_file_name`).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from neural_ras.validation import check_file_name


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


def register_resolvers() -> None:
    """Register the ``file_name`` resolver (``${file_name:<value>,<key>}``) once per process."""
    from omegaconf import OmegaConf

    if not OmegaConf.has_resolver("file_name"):
        OmegaConf.register_new_resolver("file_name", lambda value, key="name": check_file_name(str(key), str(value)))


register_resolvers()
