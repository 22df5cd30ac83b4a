"""Every command the documentation shows runs as written (:mod:`documented_commands` finds them in README.md, the
configs' comments and each tool's ``--help``): each composes and passes every check its tool makes before it
starts (``plan_grid``, ``plan_ras``, ``plan_train``, verify's settings), on the command's own grid; the grid and
RAS runs of the small problems then run to the end on a tiny grid. Training runs (minutes) and the values of
the large problems (a tiny grid cannot hold their I_M) are checked up to their start only. Output paths go to a
temporary folder, a chained value's dependency folder is a stand-in of the problem's own values."""

from __future__ import annotations

from pathlib import Path

import pytest
from documented_commands import TOOLS, Command, config_commands, help_commands, readme_commands
from hydra import compose, initialize_config_dir
from train_configs import stand_in_dependencies

from neural_ras.configs import config_dir
from neural_ras.problem import Problem
from neural_ras.runtime import Runtime
from neural_ras.workflows.config_store import check_groups, check_renamed, register
from neural_ras.workflows.grid import plan_grid, run_grid
from neural_ras.workflows.ras import plan_ras, run_ras
from neural_ras.workflows.train import plan_train

TINY = {"cart1d": ([41], [21]), "cart1d_disturbed": ([81], [21]), "paper_di1": ([41, 41], [21, 21])}
"""The problems whose documented grid and RAS commands run to the end here: grid and candidate shapes."""
PATH_KEYS = ("output_dir", "grid_dir")
pytestmark = pytest.mark.usefixtures("one_thread")


def _compose(tool: str, args: list[str]):
    register()
    with initialize_config_dir(version_base="1.3", config_dir=str(config_dir())):
        return compose(tool, overrides=args)


def _help_commands() -> list[Command]:
    out = []
    for tool in ("grid", "ras", "train"):
        register()
        with initialize_config_dir(version_base="1.3", config_dir=str(config_dir())):
            cfg = compose(tool, return_hydra_config=True)
        out += help_commands(tool, str(cfg.hydra.help.header))
    return out


COMMANDS = readme_commands() + config_commands() + _help_commands()


def test_the_documentation_shows_commands_of_every_tool() -> None:
    assert {c.tool for c in COMMANDS} == set(TOOLS)
    assert len([c for c in COMMANDS if c.where.startswith("README")]) >= 20
    assert {c.where.split(":")[0] for c in COMMANDS} >= {"README.md", "conf/grid.yaml", "conf/ras.yaml",
                                                           "conf/train.yaml", "neural-ras-grid --help"}


def _with_paths(args: tuple[str, ...], paths: dict[str, str]) -> list[str]:
    """``args`` with each path key of ``paths`` pointed at the test's folders (replaced or added)."""
    out = [a for a in args if a.split("=", 1)[0] not in paths]
    return out + [f"{key}={value}" for key, value in paths.items()]


@pytest.fixture(scope="module")
def grid_cache(tmp_path_factory) -> Path:
    """The grid values the RAS commands share, one folder per problem (solved by the first that needs them)."""
    return tmp_path_factory.mktemp("grid_values")


def _problem_of(tool: str, args: list[str]) -> str:
    cfg = _compose(tool, args)
    return str(cfg.problem.name)


def _grid(command: Command, tmp_path: Path) -> None:
    args = _with_paths(command.args, {"output_dir": str(tmp_path / "grid"), "progress": "false", "plot": "false"})
    plan_grid(_compose("grid", args), Runtime())
    name = _problem_of("grid", args)
    if name in TINY:
        run_grid(_compose("grid", [*args, f"grid.shape={TINY[name][0]}".replace(" ", "")]))


def _ras(command: Command, tmp_path: Path, grid_cache: Path) -> None:
    name = _problem_of("ras", list(command.args))
    solver = sorted(a for a in command.args if a.startswith("solver."))  # other values: another folder
    folder = grid_cache / "_".join([name, *(a.replace("=", "-") for a in solver)])
    args = _with_paths(command.args, {"output_dir": str(tmp_path / "ras"), "grid_dir": str(folder), "plot": "false"})
    cfg = _compose("ras", args)
    plan_ras(cfg, Runtime())
    if name in TINY and cfg.source == "grid":
        shape, candidates = (str(s).replace(" ", "") for s in TINY[name])
        run_ras(_compose("ras", [*args, f"grid.shape={shape}", f"candidates.shape={candidates}",
                                 "gate.scenario_runs=100"]))


def _train(command: Command, tmp_path: Path) -> None:
    args = [a.replace("<grid_dir>", "STAND_IN") for a in command.args]
    args = _with_paths(tuple(args), {"output_dir": str(tmp_path / "run")})
    cfg = _compose("train", args)
    if any(a.startswith("value_settings.chained_to=") for a in args):
        folder = stand_in_dependencies(tmp_path, Problem.from_config(cfg.problem))
        args = [f"value_settings.chained_to={folder}" if a.startswith("value_settings.chained_to=") else a
                for a in args]
        cfg = _compose("train", args)
    plan_train(cfg, Runtime())


def _verify(command: Command, tmp_path: Path) -> None:
    from neural_ras.cli.verify import build_settings

    run_dir, *overrides = command.args
    assert not run_dir.count("="), f"RUN_DIR comes first: {command}"
    build_settings(overrides)


@pytest.mark.parametrize("command", COMMANDS, ids=str)
def test_a_documented_command_runs_as_written(command: Command, tmp_path: Path, grid_cache: Path) -> None:
    check_renamed(command.tool, command.args)  # what the tool refuses before Hydra composes
    check_groups(command.tool, command.args)
    if command.tool == "grid":
        _grid(command, tmp_path)
    elif command.tool == "ras":
        _ras(command, tmp_path, grid_cache)
    elif command.tool == "train":
        _train(command, tmp_path)
    else:
        _verify(command, tmp_path)
