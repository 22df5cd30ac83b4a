"""The shipped Hydra configs: where they live, the resolver their output paths use, config nodes as
plain Python containers, and the config schemas of settings dataclasses (:func:`structured`).

Output paths name a part by ``${file_name:${problem.name},problem.name}``: the resolver returns the name
when it is a plain file name and otherwise fails naming the key, so a name such as ``../../escape``
stops Hydra before it creates any folder (:func:`neural_ras.validation.check_file_name`). A tool's
``--help`` lists its own config groups (:data:`TOOL_GROUPS`) through ``${tool_groups:<tool>}``.
"""

from __future__ import annotations

import collections.abc
import dataclasses
import enum
import functools
import pathlib
import types
import typing
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, TypeVar

from neural_ras.validation import check_file_name

T = TypeVar("T")
TOOL_GROUPS: dict[str, tuple[str, ...]] = {
    "grid": ("problem", "solver", "grid_overrides", "paths"),
    "ras": ("problem", "solver", "grid_overrides", "paths"),
    "train": ("problem", "experiment", "model", "trainer", "callbacks", "logger", "supervision", "init", "paths"),
}
"""The config groups (``conf/<group>/``) each Hydra tool composes from (``hydra/...`` besides); the others
are another tool's."""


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


def checked(name: str, cfg: Mapping[str, Any] | None, keys: Sequence[str]) -> dict[str, Any]:
    """``cfg`` as a plain dict, with a ValueError naming any key not in ``keys``."""
    cfg = dict(to_plain(cfg) or {})
    unknown = sorted(set(cfg) - set(keys))
    if unknown:
        raise ValueError(f"{name} has unknown keys {unknown}; expected some of {list(keys)}")
    return cfg


def section(cls: type[T], name: str, cfg: Mapping[str, Any] | None) -> T:
    """The settings ``cls`` of config section ``name`` from a mapping or config node (None: the defaults)."""
    return cls(**checked(name, cfg, [f.name for f in dataclasses.fields(cls)]))


def group_options(group: str) -> list[str]:
    """The options of config group ``group``: its ``conf/<group>/*.yaml`` files (sub-folders as ``sub/name``; the
    ``base/`` configs other options start from are left out)."""
    folder = config_dir() / group
    names = (p.relative_to(folder).with_suffix("") for p in folder.rglob("*.yaml"))
    return sorted(str(name) for name in names if name.parts[0] != "base")


def tool_groups(tool: str) -> str:
    """``--help``'s list of ``tool``'s config groups (:data:`TOOL_GROUPS`), one line each with its options."""
    return "\n".join(f"{group}: {', '.join(group_options(group))}" for group in TOOL_GROUPS[str(tool)])


def register_resolvers() -> None:
    """Register the ``file_name`` resolver (``${file_name:<value>,<key>}``) and ``tool_groups``
    (``${tool_groups:<tool>}``, :func:`tool_groups`) once per process."""
    from omegaconf import OmegaConf

    if not OmegaConf.has_resolver("file_name"):
        OmegaConf.register_new_resolver("file_name", lambda value, key="name": check_file_name(str(key), str(value)))
    if not OmegaConf.has_resolver("tool_groups"):
        OmegaConf.register_new_resolver("tool_groups", tool_groups)


_PLAIN = (int, float, str, bool)
_SEQUENCES = (tuple, list, collections.abc.Sequence, collections.abc.MutableSequence)
_MAPPINGS = (dict, collections.abc.Mapping, collections.abc.MutableMapping)


def _oc_type(annotation: Any, target: bool = False) -> Any:
    """The OmegaConf field type standing in for ``annotation``: ``X | None`` of a supported ``X`` kept, plain
    scalars, enums and paths kept, sequences -> ``list[X]``, mappings -> ``dict[str, X]``, a settings
    dataclass -> its :func:`structured` twin, anything else (a union such as ``bool | str``) -> ``Any``."""
    origin = typing.get_origin(annotation)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(annotation) if a is not type(None)]
        if len(args) == 1:
            inner = _oc_type(args[0], target)
            return Any if inner is Any else inner | None
        return Any
    if annotation in _PLAIN or annotation is pathlib.Path:
        return annotation
    if isinstance(annotation, type) and issubclass(annotation, enum.Enum):
        return annotation
    if dataclasses.is_dataclass(annotation) and isinstance(annotation, type):
        return structured(annotation, target=target)
    if origin in _SEQUENCES or annotation in _SEQUENCES:
        args = [a for a in typing.get_args(annotation) if a is not Ellipsis]
        inner = {_oc_type(a, target) for a in args}
        return list[inner.pop() if len(inner) == 1 else Any]
    if origin in _MAPPINGS or annotation in _MAPPINGS:
        args = typing.get_args(annotation)
        return dict[str, _oc_type(args[1], target) if len(args) == 2 else Any]
    return Any


def _twin_value(value: Any, target: bool) -> Any:
    """A default as its schema holds it: tuples as lists, settings dataclasses as their twins."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        twin = structured(type(value), target=target)
        return twin(**{f.name: _twin_value(getattr(value, f.name), target) for f in dataclasses.fields(value)})
    if isinstance(value, (tuple, list)):
        return [_twin_value(v, target) for v in value]
    if isinstance(value, Mapping):
        return {k: _twin_value(v, target) for k, v in value.items()}
    return value


def _schema_field(f: dataclasses.Field, target: bool) -> dataclasses.Field:
    """The twin's field of ``f``: the same default, mutable ones (lists, dicts, dataclasses) made by a factory."""
    from omegaconf import MISSING

    if f.default is not dataclasses.MISSING:
        default = f.default
    elif f.default_factory is not dataclasses.MISSING:
        default = f.default_factory()
    else:
        return dataclasses.field(default=MISSING)
    value = _twin_value(default, target)
    if isinstance(value, (list, dict)) or dataclasses.is_dataclass(value):
        return dataclasses.field(default_factory=functools.partial(_twin_value, default, target))
    return dataclasses.field(default=value)


def structured(cls: type, *, target: bool = False) -> type:
    """The config schema of the settings dataclass ``cls``: a (non-frozen, cached) dataclass with ``cls``'s
    field names and defaults, typed so that OmegaConf checks every key and value (:func:`_oc_type`; what
    it cannot type is left to ``cls``'s own ``__post_init__``). With ``target``, a leading ``_target_``
    names ``cls`` (nested settings name theirs), so ``hydra.utils.instantiate`` builds the frozen class.

    OmegaConf then refuses an unknown key (``Key 'bogus' not in 'ModelOptionsSchema'``) and a value of the
    wrong type (``Value 'abc' of type 'str' could not be converted to Integer``), naming the full key."""
    if not (dataclasses.is_dataclass(cls) and isinstance(cls, type)):
        raise TypeError(f"structured() needs a dataclass, got {cls!r}")
    return _structured(cls, bool(target))


@functools.cache
def _structured(cls: type, target: bool) -> type:
    """:func:`structured`, made once per ``(cls, target)``."""
    hints = typing.get_type_hints(cls)
    specs: list[tuple[str, Any, dataclasses.Field]] = []
    if target:
        specs.append(("_target_", str, dataclasses.field(default=f"{cls.__module__}.{cls.__qualname__}")))
    for f in dataclasses.fields(cls):
        kind = _oc_type(hints[f.name], target)
        specs.append((f.name, kind, _schema_field(f, target)))
    name = f"{cls.__name__}Schema"
    schema = dataclasses.make_dataclass(name, specs)
    schema.__doc__ = f"The config schema of :class:`{cls.__module__}.{cls.__qualname__}` (:func:`structured`)."
    return _picklable(schema, name + ("Target" if target else ""))


def _picklable(schema: type, name: str) -> type:
    """``schema`` as an attribute ``name`` (made unique) of this module, so a config holding it pickles."""
    unique, count = name, 1
    while unique in globals():
        count += 1
        unique = f"{name}{count}"
    schema.__module__, schema.__qualname__ = __name__, unique
    globals()[unique] = schema
    return schema


register_resolvers()
