"""``neural_ras.configs.structured``: a frozen settings dataclass's config schema, its defaults taken from the
class, OmegaConf's own errors for an unknown key and a value of the wrong type, and the instantiate round
trip of its ``_target_`` form."""

from __future__ import annotations

import dataclasses
import pickle
import typing
from collections.abc import Sequence
from dataclasses import dataclass, field

import hydra
import pytest
from omegaconf import OmegaConf
from omegaconf.errors import ConfigKeyError, ValidationError

from neural_ras.configs import structured
from neural_ras.neural.options import ModelOptions


@dataclass(frozen=True)
class Inner:
    """A nested section."""

    level: float = 0.5
    shape: tuple[int, ...] = (3, 4)


@dataclass(frozen=True)
class Outer:
    """Every kind of field the settings dataclasses use."""

    count: int = 2
    rate: float = 1e-3
    name: str = "x"
    on: bool = False
    limit: float | None = None
    lows: Sequence[float] | None = None
    pair: tuple[int, int] = (1, 2)
    either: bool | str = "auto"
    inner: Inner = field(default_factory=Inner)
    mapping: dict[str, float] = field(default_factory=lambda: {"a": 1.0})

    def __post_init__(self) -> None:
        if self.count < 1:
            raise ValueError(f"count must be >= 1, got {self.count}")


def test_the_schema_has_the_class_fields_and_defaults():
    schema = structured(Outer)
    assert [f.name for f in dataclasses.fields(schema)] == [f.name for f in dataclasses.fields(Outer)]
    cfg = OmegaConf.structured(schema)
    assert OmegaConf.to_container(cfg) == {
        "count": 2, "rate": 1e-3, "name": "x", "on": False, "limit": None, "lows": None, "pair": [1, 2],
        "either": "auto", "inner": {"level": 0.5, "shape": [3, 4]}, "mapping": {"a": 1.0},
    }
    built = Outer(**{**OmegaConf.to_container(cfg), "inner": Inner(**OmegaConf.to_container(cfg.inner))})
    assert dataclasses.replace(built, pair=tuple(built.pair)) == dataclasses.replace(Outer(), inner=built.inner)
    assert structured(ModelOptions)().width == ModelOptions().width == 64  # defaults come from the class


def test_the_schema_types_follow_the_annotations():
    hints = typing.get_type_hints(structured(Outer))
    assert hints["count"] is int and hints["rate"] is float and hints["name"] is str and hints["on"] is bool
    assert hints["limit"] == float | None
    assert hints["lows"] == list[float] | None
    assert hints["pair"] == list[int]
    assert hints["either"] is typing.Any  # OmegaConf cannot type bool | str: left to __post_init__
    assert hints["inner"] is structured(Inner)
    assert hints["mapping"] == dict[str, float]
    assert Outer.__dataclass_params__.frozen and not structured(Outer).__dataclass_params__.frozen


def test_the_schema_is_cached_and_its_mutable_defaults_are_fresh():
    assert structured(Outer) is structured(Outer, target=False)
    assert structured(Outer, target=True) is structured(Outer, target=True) is not structured(Outer)
    first, second = structured(Outer)(), structured(Outer)()
    first.pair.append(3)
    first.inner.shape.append(5)
    assert second.pair == [1, 2] and second.inner.shape == [3, 4]
    cfg = OmegaConf.structured(structured(Outer, target=True))
    assert pickle.loads(pickle.dumps(cfg)) == cfg


def test_an_unknown_key_and_a_bad_type_are_refused_by_omegaconf():
    cfg = OmegaConf.structured(structured(Outer))
    with pytest.raises(ConfigKeyError, match="Key 'bogus' not in 'OuterSchema'"):
        OmegaConf.merge(cfg, OmegaConf.from_dotlist(["bogus=1"]))
    with pytest.raises(ConfigKeyError, match="Key 'colour' not in 'InnerSchema'"):
        OmegaConf.merge(cfg, OmegaConf.from_dotlist(["inner.colour=red"]))
    with pytest.raises(ValidationError, match="Value 'abc' of type 'str' could not be converted to Float"):
        OmegaConf.merge(cfg, OmegaConf.from_dotlist(["rate=abc"]))
    with pytest.raises(ValidationError, match="Value 'abc' of type 'str' could not be converted to Integer"):
        OmegaConf.merge(cfg, OmegaConf.from_dotlist(["pair=[1,abc]"]))
    merged = OmegaConf.merge(cfg, OmegaConf.from_dotlist(["rate=2", "limit=3", "either=true", "lows=[0,1]"]))
    assert merged.rate == 2.0 and isinstance(merged.rate, float) and merged.limit == 3.0 and merged.either is True


def test_target_names_the_frozen_class_and_instantiate_builds_it():
    cfg = OmegaConf.structured(structured(Outer, target=True))
    assert cfg._target_ == f"{__name__}.Outer" and cfg.inner._target_ == f"{__name__}.Inner"
    cfg.count = 5
    cfg.inner.level = 0.25
    built = hydra.utils.instantiate(cfg, _convert_="all")
    assert isinstance(built, Outer) and isinstance(built.inner, Inner)
    assert built.count == 5 and built.inner.level == 0.25 and built.pair == [1, 2] and built.either == "auto"
    cfg.count = 0
    with pytest.raises(Exception, match="count must be >= 1, got 0"):  # the class's own check
        hydra.utils.instantiate(cfg)
    model = hydra.utils.instantiate(OmegaConf.structured(structured(ModelOptions, target=True)))
    assert model == ModelOptions()


def test_only_dataclasses_have_a_schema():
    with pytest.raises(TypeError, match="needs a dataclass"):
        structured(dict)
