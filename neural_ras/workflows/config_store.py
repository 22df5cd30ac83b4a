"""The config schemas of every tool (``neural-ras-grid``, ``neural-ras-ras``, ``neural-ras-train``,
``neural-ras-verify``) in Hydra's ConfigStore (:func:`register`), and the keys and values that were renamed
(:func:`check_renamed`).

Every schema-backed section is the :func:`~neural_ras.configs.structured` twin of its settings dataclass,
so its defaults are written once, in Python, and OmegaConf refuses an unknown key or a value of the wrong
type while Hydra composes. The YAML files hold only what differs from those defaults, following Hydra's
pattern for a schema under a config: each tool's config (``conf/<tool>.yaml``) starts its defaults list with
``<tool>_schema``, the options of the ``model``, ``supervision`` and ``init`` groups with ``base_<group>``, each
followed by ``_self_``. ``--cfg job`` prints a tool's composed config. The settings the library takes
(``SolverSettings``, ``PropagationSettings`` with its ``ACSSettings``, ``GateSettings``,
``CertificationSettings``) carry a ``_target_`` and are instantiated; the others are built by
:func:`~neural_ras.configs.section`.

Lightning's own nodes (``trainer``, ``callbacks``, ``logger``: ``_target_`` nodes of Lightning classes),
``paths`` and the ``problem`` (checked by :class:`~neural_ras.problem.Problem`) stay plain YAML (``Any``).
The top-level choices (``value``, ``seed``, ``output_dir``, ...) are typed here and given in
``conf/train.yaml`` with their documentation. ``per_value`` maps a value name to overrides of
``value_settings`` (:func:`neural_ras.workflows.references.check_per_value` checks both levels).
"""

from __future__ import annotations

import dataclasses
import functools
import re
from collections.abc import Sequence
from typing import Any

from omegaconf import MISSING

from neural_ras.certification.gate import GateSettings
from neural_ras.certification.proof.settings import ProofSettings
from neural_ras.certification.settings import CertificationSettings, NeuralRunSettings, RobustnessSettings
from neural_ras.configs import TOOL_GROUPS, config_dir, structured
from neural_ras.grid.settings import SolverSettings
from neural_ras.grid.storage import ValueStorage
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
from neural_ras.propagation.settings import PropagationSettings
from neural_ras.runtime import Runtime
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
    "runtime": Runtime,
}
"""``neural-ras-train``'s schema-backed sections and their settings classes."""
GROUPS = ("model", "supervision", "init")
"""The sections that are config groups (``conf/<group>/*.yaml``); each option extends ``base_<group>``."""
TRAIN_TOP: tuple[tuple[str, Any], ...] = (
    ("problem", Any), ("paths", Any), ("trainer", Any), ("callbacks", Any), ("logger", Any),
    ("value", str), ("seed", int), ("output_dir", str),
    ("ckpt_path", str | None), ("plot", bool),
)
"""The top-level keys of ``conf/train.yaml`` besides the sections, with their types (values in the YAML)."""
GRID_SECTIONS: dict[str, type] = {"solver": SolverSettings, "runtime": Runtime}
"""``neural-ras-grid``'s schema-backed sections."""
GRID_TOP: tuple[tuple[str, Any], ...] = (
    ("problem", Any), ("paths", Any), ("grid", Any), ("output_dir", str),
    ("values", list[str] | None), ("value_set", str), ("reach_avoid", bool), ("plot", bool), ("progress", bool),
)
"""``conf/grid.yaml``'s other top-level keys (values in the YAML)."""
RAS_SECTIONS: dict[str, type] = {
    "solver": SolverSettings, "ras": PropagationSettings, "gate": GateSettings, "certification": CertificationSettings,
    "neural": NeuralRunSettings, "robustness": RobustnessSettings, "storage": ValueStorage, "runtime": Runtime,
    "proof": ProofSettings,
}
"""``neural-ras-ras``'s schema-backed sections."""
RAS_TOP: tuple[tuple[str, Any], ...] = (
    ("problem", Any), ("paths", Any), ("grid", Any), ("candidates", Any), ("output_dir", str),
    ("source", str), ("grid_dir", str), ("runs", str | None), ("checkpoint", str), ("compare_grid", bool),
    ("plot", bool),
)
"""``conf/ras.yaml``'s other top-level keys (values in the YAML)."""
INSTANTIATED: tuple[type, ...] = (SolverSettings, PropagationSettings, GateSettings, CertificationSettings)
"""The settings whose schema names them in ``_target_`` (built by ``hydra.utils.instantiate``)."""

RUNTIME_KEYS = {"threads": "runtime.threads", "solver.num_threads": "runtime.threads",
                "solver.compile": "runtime.compile"}
RENAMED_KEYS: dict[str, dict[str, str]] = {
    "verify": {"grid_values": "reference=file path=<npz>"},
    "train": {"threads": "runtime.threads"},
    "grid": {**RUNTIME_KEYS, "mode": "value_set (auto | robust | paper | both)"},
    "ras": {**RUNTIME_KEYS, "ras.num_threads": "runtime.threads", "values": "source (grid | neural)",
            "ras.acs.held_step": "ras.acs.held_step_margins", "neural_margin.factor": "neural.margin_factor",
            "neural_margin.band": "neural.margin_band", "neural_margin": "neural.margin_factor and neural.margin_band",
            "neural_stabilize_rate": "neural.stabilize_rate"},
}
"""Tool -> old key (dotted) -> what replaces it (refused with exit code 2 and a line naming the new key)."""
RENAMED_VALUES: dict[str, dict[tuple[str, str], str]] = {
    "train": {("value", "all"): "value=paper (the paper's values; value=robust: robust mode's)"},
}
"""Tool -> (key, old value) -> what replaces it."""


def _open_mapping() -> Any:
    """An empty mapping that takes new keys after Hydra has closed the config (``per_value={rclvf: {...}}``
    as well as ``+per_value.rclvf.horizon=20``; its keys are checked when the run starts)."""
    from omegaconf import OmegaConf

    return OmegaConf.create({}, flags={"struct": False})


def _tool_schema(name: str, top: Sequence[tuple[str, Any]], sections: dict[str, type],
                 extra: Sequence[tuple[str, Any, Any]] = ()) -> type:
    """A tool's schema: its top-level keys (types only: values in the YAML), ``extra`` fields and its sections
    (:func:`~neural_ras.configs.structured`, with ``_target_`` for :data:`INSTANTIATED`)."""
    specs: list[tuple[str, Any, Any]] = [(key, kind, dataclasses.field(default=MISSING)) for key, kind in top]
    specs += list(extra)
    for key, cls in sections.items():
        twin = structured(cls, target=cls in INSTANTIATED)
        specs.append((key, twin, dataclasses.field(default_factory=twin)))
    schema = dataclasses.make_dataclass(name, specs)
    schema.__module__ = __name__
    globals()[name] = schema  # a config holding it pickles
    return schema


@functools.cache
def train_schema() -> type:
    """The schema of ``conf/train.yaml``: the top-level keys (:data:`TRAIN_TOP`), ``per_value`` and every
    section of :data:`TRAIN_SECTIONS`."""
    per_value = ("per_value", dict[str, Any], dataclasses.field(default_factory=_open_mapping))
    return _tool_schema("TrainSchema", TRAIN_TOP, TRAIN_SECTIONS, [per_value])


@functools.cache
def grid_schema() -> type:
    """The schema of ``conf/grid.yaml`` (:data:`GRID_TOP`, :data:`GRID_SECTIONS`)."""
    return _tool_schema("GridSchema", GRID_TOP, GRID_SECTIONS)


@functools.cache
def ras_schema() -> type:
    """The schema of ``conf/ras.yaml`` (:data:`RAS_TOP`, :data:`RAS_SECTIONS`)."""
    return _tool_schema("RasSchema", RAS_TOP, RAS_SECTIONS)


def register() -> None:
    """Store the schemas in Hydra's ConfigStore (``<tool>_schema`` of each tool and ``base_<group>`` in each of
    :data:`GROUPS`); calling it again changes nothing."""
    from hydra.core.config_store import ConfigStore

    store = ConfigStore.instance()
    schemas = {"train_schema": train_schema, "verify_schema": functools.partial(structured, VerifySettings),
               "grid_schema": grid_schema, "ras_schema": ras_schema}
    if all(f"{name}.yaml" in store.repo for name in schemas):
        return
    for group in GROUPS:
        store.store(group=group, name=f"base_{group}", node=structured(TRAIN_SECTIONS[group]))
    for name, schema in schemas.items():
        store.store(name=name, node=schema())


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
        parts = key.split(".")
        old = next((".".join(parts[:n]) for n in range(len(parts), 0, -1) if ".".join(parts[:n]) in keys), None)
        if old is not None:
            raise ValueError(f"{old} was renamed: use {keys[old]}")
        if (key, value) in values:
            raise ValueError(f"{key}={value} was renamed: use {values[key, value]}")


def renamed_key_in(tool: str, message: str) -> str | None:
    """What replaces the renamed key an OmegaConf composition error names (``full_key: solver.num_threads``,
    from a user's YAML file rather than an override), or None when it names none of ``tool``'s
    :data:`RENAMED_KEYS`."""
    match = re.search(r"full_key: ([\w.]+)", message)
    keys = RENAMED_KEYS.get(tool, {})
    if match is None or match.group(1) not in keys:
        return None
    return f"{match.group(1)} was renamed: use {keys[match.group(1)]}"


def check_groups(tool: str, overrides: Sequence[str]) -> None:
    """A ValueError naming ``tool``'s config groups when ``overrides`` choose an option of another tool's group
    (``neural-ras-grid +experiment=...``: a group of ``neural-ras-train``); keys inside a section
    (``model.width``) are left to the schema."""
    own = TOOL_GROUPS.get(tool)
    if own is None:
        return
    groups = {p.name for p in config_dir().iterdir() if p.is_dir() and not p.name.startswith(("_", "."))}
    for override in overrides:
        key, value = _override_key_value(override)
        group = key.split("@")[0].split("/")[0]
        if (value is None and not override.startswith("~")) or "." in key.split("@")[0] or group == "hydra":
            continue
        if group in groups and group not in own:
            users = [f"neural-ras-{name}" for name, listed in TOOL_GROUPS.items() if group in listed]
            raise ValueError(f"{override}: neural-ras-{tool} has no config group {group!r} (a group of "
                             f"{', '.join(users) or 'no tool'}); its groups: {', '.join(own)}")
