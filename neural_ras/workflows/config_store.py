"""The config schemas of ``neural-ras-train`` and ``neural-ras-verify`` in Hydra's ConfigStore
(:func:`register`), and the keys and values that were renamed (:func:`check_renamed`).

Every schema-backed section is the :func:`~neural_ras.configs.structured` twin of its settings dataclass,
so its defaults are written once, in Python, and OmegaConf refuses an unknown key or a value of the wrong
type while Hydra composes. The YAML files hold only what differs from those defaults, following Hydra's
pattern for a schema under a config: ``conf/train.yaml``'s defaults list starts with ``train_schema``, the
options of the ``model``, ``supervision`` and ``init`` groups with ``base_<group>``, each followed by
``_self_``. ``neural-ras-train --cfg job`` prints the composed config.

Lightning's own nodes (``trainer``, ``callbacks``, ``logger``: ``_target_`` nodes of Lightning classes),
``paths`` and the ``problem`` (checked by :class:`~neural_ras.problem.Problem`) stay plain YAML (``Any``).
The top-level choices (``value``, ``seed``, ``threads``, ``output_dir``, ...) are typed here and given in
``conf/train.yaml`` with their documentation. ``per_value`` maps a value name to overrides of
``value_settings`` (:func:`neural_ras.workflows.references.check_per_value` checks both levels).
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Sequence
from typing import Any

from omegaconf import MISSING

from neural_ras.configs import structured
from neural_ras.neural.options import (
    InitOptions,
    LossOptions,
    ModelOptions,
    OptimOptions,
    StepOptions,
    SupervisionOptions,
    ValueSettings,
)
from neural_ras.neural.reference_options import ValidationSettings
from neural_ras.neural.sampler_options import SamplerOptions
from neural_ras.workflows.verify import VerifySettings

TRAIN_SECTIONS: dict[str, type] = {
    "model": ModelOptions,
    "supervision": SupervisionOptions,
    "init": InitOptions,
    "value_settings": ValueSettings,
    "sampler": SamplerOptions,
    "optim": OptimOptions,
    "loss": LossOptions,
    "train_step": StepOptions,
    "validation": ValidationSettings,
}
"""``neural-ras-train``'s schema-backed sections and their settings classes."""
GROUPS = ("model", "supervision", "init")
"""The sections that are config groups (``conf/<group>/*.yaml``); each option extends ``base_<group>``."""
TRAIN_TOP: tuple[tuple[str, Any], ...] = (
    ("problem", Any), ("paths", Any), ("trainer", Any), ("callbacks", Any), ("logger", Any),
    ("task_name", str), ("value", str), ("seed", int), ("threads", int | None), ("output_dir", str),
    ("ckpt_path", str | None), ("plot", bool),
)
"""The top-level keys of ``conf/train.yaml`` besides the sections, with their types (values in the YAML)."""

RENAMED_KEYS: dict[str, dict[str, str]] = {
    "verify": {"grid_values": "reference=file path=<npz>"},
}
"""Tool -> old key -> what replaces it (refused with exit code 2 and a line naming the new key)."""
RENAMED_VALUES: dict[str, dict[tuple[str, str], str]] = {
    "train": {("value", "all"): "value=paper (the paper's values; value=robust: robust mode's)"},
}
"""Tool -> (key, old value) -> what replaces it."""


def _open_mapping() -> Any:
    """An empty mapping that takes new keys after Hydra has closed the config (``per_value={rclvf: {...}}``
    as well as ``+per_value.rclvf.horizon=20``; its keys are checked when the run starts)."""
    from omegaconf import OmegaConf

    return OmegaConf.create({}, flags={"struct": False})


@functools.cache
def train_schema() -> type:
    """The schema of ``conf/train.yaml``: the top-level keys (:data:`TRAIN_TOP`), ``per_value`` and every
    section of :data:`TRAIN_SECTIONS`."""
    specs: list[tuple[str, Any, Any]] = [(name, kind, dataclasses.field(default=MISSING)) for name, kind in TRAIN_TOP]
    specs.append(("per_value", dict[str, Any], dataclasses.field(default_factory=_open_mapping)))
    for name, cls in TRAIN_SECTIONS.items():
        specs.append((name, structured(cls), dataclasses.field(default_factory=structured(cls))))
    schema = dataclasses.make_dataclass("TrainSchema", specs)
    schema.__module__ = __name__
    globals()["TrainSchema"] = schema  # a config holding it pickles
    return schema


def register() -> None:
    """Store the schemas in Hydra's ConfigStore (``train_schema``, ``verify_schema`` and ``base_<group>`` in
    each of :data:`GROUPS`); calling it again changes nothing."""
    from hydra.core.config_store import ConfigStore

    store = ConfigStore.instance()
    if "train_schema.yaml" in store.repo and "verify_schema.yaml" in store.repo:
        return
    for group in GROUPS:
        store.store(group=group, name=f"base_{group}", node=structured(TRAIN_SECTIONS[group]))
    store.store(name="train_schema", node=train_schema())
    store.store(name="verify_schema", node=structured(VerifySettings))


def _override_key_value(override: str) -> tuple[str, str | None]:
    """``(key, value)`` of a Hydra override (``+key=v``, ``++key=v``, ``~key``: the bare key)."""
    key, _, value = override.lstrip("+~").partition("=")
    return key.strip(), (value.strip() if "=" in override else None)


def check_renamed(tool: str, overrides: Sequence[str]) -> None:
    """A ValueError naming the new key or value when ``overrides`` use one of ``tool``'s renamed ones
    (:data:`RENAMED_KEYS`, :data:`RENAMED_VALUES`)."""
    keys, values = RENAMED_KEYS.get(tool, {}), RENAMED_VALUES.get(tool, {})
    for override in overrides:
        key, value = _override_key_value(override)
        top = key.split(".")[0]
        if top in keys:
            raise ValueError(f"{top} was renamed: use {keys[top]}")
        if (key, value) in values:
            raise ValueError(f"{key}={value} was renamed: use {values[key, value]}")
