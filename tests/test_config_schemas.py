"""The shipped configs against their schemas (:mod:`neural_ras.workflows.config_store`): every experiment and
group option composes and each section builds its settings object, no shipped YAML repeats a Python default,
renamed keys and values are refused naming the new ones, and ``per_value`` is checked at both levels."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import pytest
import yaml
from hydra import compose, initialize_config_dir
from hydra.errors import ConfigCompositionException
from omegaconf import OmegaConf
from train_configs import compose_train

from neural_ras.configs import config_dir, section
from neural_ras.problem import Problem
from neural_ras.workflows.config_store import (
    GRID_SECTIONS,
    GRID_TOP,
    GROUPS,
    RAS_SECTIONS,
    RAS_TOP,
    TRAIN_SECTIONS,
    TRAIN_TOP,
    check_renamed,
    register,
)
from neural_ras.workflows.references import check_per_value, value_settings_for
from neural_ras.workflows.train_checks import check_config
from neural_ras.workflows.verify import VerifySettings

CONF = config_dir()
EXPERIMENTS = sorted(p.stem for p in (CONF / "experiment").glob("*.yaml"))
GROUP_OPTIONS = [f"{group}={p.stem}" for group in GROUPS for p in sorted((CONF / group).glob("*.yaml"))]
TINY = ["problem=cart1d", "model.width=8", "model.depth=1", "sampler.batch_size=16", "validation.reference=none",
        "trainer.max_steps=2", "sampler.curriculum_steps=1", "plot=false"]


def _settings_of(cfg) -> dict[str, object]:
    """Every schema-backed section of a composed training config as its settings object."""
    return {key: section(cls, key, cfg[key]) for key, cls in TRAIN_SECTIONS.items()}


@pytest.mark.parametrize("override", [f"experiment={name}" for name in EXPERIMENTS] + GROUP_OPTIONS)
def test_every_shipped_config_composes_and_builds_its_settings(override, tmp_path):
    cfg = compose_train([override, f"output_dir={tmp_path}"])
    if cfg.validation.reference == "file":  # the chained experiments: the grid folder is the user's
        cfg.validation.path = str(tmp_path)
    built = _settings_of(cfg)
    for key, cls in TRAIN_SECTIONS.items():
        assert isinstance(built[key], cls)
        assert OmegaConf.get_type(cfg, key).__name__ == f"{cls.__name__}Schema"
    problem = Problem.from_config(cfg.problem)
    assert cfg.value in problem.all_value_names()
    assert value_settings_for(cfg, cfg.value) == built["value_settings"]


def test_the_verify_config_composes_to_its_settings():
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose("verify", overrides=["gates.min_iou=0.9", "grid_shape=[41]"])
    settings = section(VerifySettings, "verify", cfg)
    assert settings == VerifySettings(grid_shape=[41], gates={"min_iou": 0.9})
    assert settings.accuracy == "high" and settings.reference == "solve" and settings.band == 0.1
    assert set(cfg) == {f.name for f in dataclasses.fields(VerifySettings)}


def _defaults(cls: type) -> dict[str, object]:
    out = {}
    for f in dataclasses.fields(cls):
        value = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        out[f.name] = list(value) if isinstance(value, tuple) else value
    return out


def _body(path: Path) -> dict:
    data = yaml.safe_load(path.read_text()) or {}
    data.pop("defaults", None)
    return data


def _repeated(values: dict, defaults: dict, inherited: dict, where: str) -> list[str]:
    """``where.key`` for every value equal to what it would be without it (a base config's, else the default)."""
    return [f"{where}.{key} = {value!r}" for key, value in values.items()
            if key in defaults and value == inherited.get(key, defaults[key])]


def test_no_shipped_yaml_repeats_a_python_default():
    found = []
    for path in [CONF / "train.yaml", *sorted((CONF / "experiment").rglob("*.yaml"))]:
        bases = [d for d in (yaml.safe_load(path.read_text()).get("defaults") or []) if str(d).startswith("base/")]
        inherited: dict[str, dict] = {}
        for base in bases:
            for key, values in _body(CONF / "experiment" / f"{base}.yaml").items():
                inherited.setdefault(key, {}).update(values if isinstance(values, dict) else {})
        for key, values in _body(path).items():
            if key in TRAIN_SECTIONS:
                found += _repeated(values, _defaults(TRAIN_SECTIONS[key]), inherited.get(key, {}),
                                   f"{path.relative_to(CONF)}: {key}")
    for group in GROUPS:
        for path in sorted((CONF / group).glob("*.yaml")):
            found += _repeated(_body(path), _defaults(TRAIN_SECTIONS[group]), {}, str(path.relative_to(CONF)))
    found += _repeated(_body(CONF / "verify.yaml"), _defaults(VerifySettings), {}, "verify.yaml")
    for tool, sections in (("grid", GRID_SECTIONS), ("ras", RAS_SECTIONS)):
        for key, values in _body(CONF / f"{tool}.yaml").items():
            if key in sections:
                found += _repeated(values, _defaults(sections[key]), {}, f"{tool}.yaml: {key}")
    for path in sorted((CONF / "solver").glob("*.yaml")):
        found += _repeated(_body(path), _defaults(GRID_SECTIONS["solver"]), {}, str(path.relative_to(CONF)))
    assert not found, "shipped YAML repeats the settings' defaults:\n" + "\n".join(found)


def _compose_tool(tool: str, overrides: list[str]):
    register()
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        return compose(tool, overrides=overrides)


@pytest.mark.parametrize("problem", sorted(p.stem for p in (CONF / "problem").glob("*.yaml")))
@pytest.mark.parametrize(("tool", "sections"), [("grid", GRID_SECTIONS), ("ras", RAS_SECTIONS)])
def test_the_grid_and_ras_configs_compose_for_every_problem_and_build_their_settings(tool, sections, problem):
    """Every key of ``conf/<tool>.yaml`` is a field of its schema (an unknown key would fail composition) and
    every section builds its settings object with the Python defaults the tool's YAML does not repeat."""
    from neural_ras.configs import section
    from neural_ras.workflows.common import instantiate_settings
    from neural_ras.workflows.config_store import INSTANTIATED

    cfg = _compose_tool(tool, [f"problem={problem}"])
    for key, cls in sections.items():
        built = instantiate_settings(cfg[key], key) if cls in INSTANTIATED else section(cls, key, cfg[key])
        assert built == cls(), (tool, key)
    assert set(cfg) == {name for name, _ in (GRID_TOP if tool == "grid" else RAS_TOP)} | set(sections)
    Problem.from_config(cfg.problem)


@pytest.mark.parametrize(("tool", "override", "new"), [
    ("grid", "mode=both", "value_set"), ("grid", "threads=2", "runtime.threads"),
    ("grid", "solver.compile=false", "runtime.compile"), ("ras", "values=neural", "source"),
    ("ras", "ras.acs.held_step=false", "ras.acs.held_step_margins"), ("ras", "ras.num_threads=1", "runtime.threads"),
    ("ras", "neural_stabilize_rate=1", "neural.stabilize_rate"),
    ("ras", "neural_margin.factor=2", "neural.margin_factor"), ("train", "threads=1", "runtime.threads"),
])
def test_the_tools_refuse_a_renamed_key_with_exit_2_naming_the_new_one(tool, override, new, monkeypatch, capsys):
    import importlib

    cli = importlib.import_module(f"neural_ras.cli.{tool}")
    monkeypatch.setattr("sys.argv", [f"neural-ras-{tool}", override])
    with pytest.raises(SystemExit) as exc:
        cli.main()
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"neural-ras-{tool}: error: ") and f"use {new}" in err[0]
    check_renamed(tool, [override.replace(override.split("=")[0], new.split(" ")[0])])  # the new key passes


def test_register_is_idempotent():
    from hydra.core.config_store import ConfigStore

    register()
    repo = ConfigStore.instance().repo
    before = (repo["train_schema.yaml"], repo["model"]["base_model.yaml"])
    register()
    assert (repo["train_schema.yaml"], repo["model"]["base_model.yaml"]) == before


def test_renamed_keys_and_values_are_refused_naming_the_new_ones(tmp_path):
    with pytest.raises(ValueError, match=r"^grid_values was renamed: use reference=file path=<npz>$"):
        check_renamed("verify", ["slices=3", "grid_values=x.npz"])
    with pytest.raises(ValueError, match=r"^value=all was renamed: use value=paper \(the paper's values; value=robust"):
        check_renamed("train", ["problem=cart1d", "value=all"])
    check_renamed("train", ["value=paper", "value=robust", "grid_values=x"])  # another tool's key
    with pytest.raises(ValueError, match="value=all was renamed: use value=paper"):
        check_config(compose_train([*TINY, "value=all", f"output_dir={tmp_path}"]))


def test_the_train_tool_refuses_value_all_with_exit_2(monkeypatch, capsys):
    from neural_ras.cli import train as train_cli

    monkeypatch.setattr("sys.argv", ["neural-ras-train", "problem=cart1d", "value=all"])
    with pytest.raises(SystemExit) as exc:
        train_cli.main()
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["neural-ras-train: error: value=all was renamed: use value=paper (the paper's values; "
                   "value=robust: robust mode's)"]


def test_a_renamed_key_in_a_config_file_is_named_with_its_replacement(monkeypatch, capsys, tmp_path):
    from neural_ras.cli import grid as grid_cli

    (tmp_path / "solver").mkdir()
    (tmp_path / "solver" / "mine.yaml").write_text("num_threads: 2\n")
    monkeypatch.setattr("sys.argv", ["neural-ras-grid", "--config-dir", str(tmp_path), "solver=mine",
                                     "problem=cart1d", f"output_dir={tmp_path / 'out'}"])
    with pytest.raises(SystemExit) as exc:
        grid_cli.main()
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("neural-ras-grid: error: In 'solver/mine'")
    assert err[0].endswith("; solver.num_threads was renamed: use runtime.threads")
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("form", [["per_value={rclvf: {horizon: 20, divergence_cap: 4}}"],
                                  ["+per_value.rclvf.horizon=20", "+per_value.rclvf.divergence_cap=4"]])
def test_per_value_takes_both_override_forms(form, tmp_path):
    cfg = compose_train([*TINY, "value=paper", "value_settings.horizon=1", "value_settings.rclvf_offset=0",
                         f"output_dir={tmp_path}", *form])
    assert value_settings_for(cfg, "rclvf").horizon == 20 and value_settings_for(cfg, "rclvf").divergence_cap == 4
    reach = value_settings_for(cfg, "reach_1")  # a value set's shared horizon is the converged values'
    assert reach.horizon is None and reach.divergence_cap is None
    assert check_config(cfg) == ["reach_1", "rclvf"]


@pytest.mark.parametrize(("override", "match"), [
    ("+per_value.reach_9.horizon=1", r"per_value\.reach_9: 'reach_9' is not a value of problem 'cart1d'; expected"),
    ("+per_value.rclvf.colour=red", r"per_value\.rclvf\.colour: 'colour' is not a value setting of rclvf; expected"),
    ("per_value={rclvf: 3}", r"per_value\.rclvf must map value_settings keys to values, got 3"),
    ("+per_value.rclvf.horizon=-1", r"value rclvf: value_settings\.horizon must be a finite number > 0 or null"),
])
def test_per_value_keys_are_checked_naming_both_levels(override, match, tmp_path):
    cfg = compose_train([*TINY, "value=paper", "value_settings.horizon=1", "value_settings.rclvf_offset=0",
                         f"output_dir={tmp_path}", override])
    with pytest.raises(ValueError, match=match):
        check_config(cfg)
    with pytest.raises(ValueError, match=r"per_value\.reach_9"):
        check_per_value(Problem.from_config(cfg.problem), {"reach_9": {"horizon": 1}})


def test_a_section_refuses_an_unknown_key_and_a_bad_type_while_composing(tmp_path):
    with pytest.raises(ConfigCompositionException, match=r"model\.colour") as exc:
        compose_train(["model.colour=red", f"output_dir={tmp_path}"])
    assert "Key 'colour' not in 'ModelOptionsSchema'" in str(exc.value.__cause__)
    with pytest.raises(ConfigCompositionException) as exc:
        compose_train(["optim.lr=fast", f"output_dir={tmp_path}"])
    assert "Value 'fast' of type 'str' could not be converted to Float" in str(exc.value.__cause__)
    with pytest.raises(ConfigCompositionException) as exc:
        compose_train(["validation.slices=2.5", f"output_dir={tmp_path}"])
    assert "could not be converted to Integer" in str(exc.value.__cause__)


READERS = {
    "train": ["workflows/train.py", "workflows/train_checks.py", "workflows/references.py"],
    "grid": ["workflows/grid.py", "workflows/common.py", "cli/grid.py"],
    "ras": ["workflows/ras.py", "workflows/ras_neural.py", "workflows/ras_sound.py", "workflows/common.py",
            "cli/ras.py"],
}
"""The modules that read each tool's config."""
INTERPOLATED = {"paths", "problem"}
"""Keys other keys read through ``${...}`` (``output_dir``'s root, the problem's name)."""


@pytest.mark.parametrize(("tool", "top", "sections"), [("train", TRAIN_TOP, TRAIN_SECTIONS),
                                                       ("grid", GRID_TOP, GRID_SECTIONS),
                                                       ("ras", RAS_TOP, RAS_SECTIONS)])
def test_every_top_level_key_is_read(tool, top, sections):
    """A key nobody reads is an error: each top-level key of a tool's schema is read by its workflow or
    command line (``cfg.<key>``, ``cfg["<key>"]``), or through an interpolation of its YAML."""
    package = Path(__file__).resolve().parents[1] / "neural_ras"
    source = "\n".join((package / rel).read_text() for rel in READERS[tool])
    yaml_text = (CONF / f"{tool}.yaml").read_text()
    unread = []
    for key in [name for name, _ in top] + list(sections):
        read = re.search(rf"cfg(\.|\[\"){key}\b", source) or (key in INTERPOLATED and f"${{{key}." in yaml_text)
        if not read and key not in ("trainer", "callbacks", "logger"):  # Lightning's nodes: hydra.utils.instantiate
            unread.append(key)
    assert not unread, f"{tool}: keys nobody reads: {unread}"
