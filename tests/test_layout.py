"""The package's floors, read from its own imports (ast): imports only go down, there is no import
cycle, the command-line layer is imported by nothing and the workflows by nothing but it, and no
module or function outgrows one job (docs/architecture.md has the picture)."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "neural_ras"

FLOORS: dict[str, int] = {
    # floor 1: the problem and its conventions
    "__init__": 1, "configs": 1, "dtypes": 1, "io": 1, "validation": 1, "value": 1, "dynamics": 1, "sets": 1,
    "domain": 1, "problem": 1, "problem_config": 1, "runtime": 1, "run_folder": 1, "budgets": 1,
    # floor 2: value functions (grid solver, networks) and their metrics
    "grid": 2, "neural": 2, "metrics": 2,
    # floor 3: a problem's ground truth, admissible control sets, Algorithm 1 and the closed loop
    "ground_truth": 3, "chaining": 3, "acs": 3, "propagation": 3, "controller": 3, "controller_spec": 3,
    # floor 4: certification and figures
    "certification": 4, "plotting": 4,
    # floor 5: the tools' recipes; floor 6: the command line and the Python front door
    "workflows": 5, "cli": 6, "api": 6,
}
MAX_MODULE_LINES = 400
MAX_FUNCTION_LINES = 80


def _modules() -> dict[str, Path]:
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(PACKAGE)
        if rel.parts[0] == "conf":
            continue
        parts = ["neural_ras", *rel.with_suffix("").parts]
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


MODULES = _modules()


def _imports(path: Path) -> set[str]:
    """Every ``neural_ras`` module ``path`` imports, anywhere in it (lazy imports in functions included):
    ``from pkg import name`` is an import of the submodule ``pkg.name`` when there is one, else of ``pkg``."""
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names if alias.name in MODULES)
        elif isinstance(node, ast.ImportFrom) and node.module in MODULES and node.level == 0:
            for alias in node.names:
                found.add(f"{node.module}.{alias.name}" if f"{node.module}.{alias.name}" in MODULES else node.module)
    return found


def _floor(module: str) -> int:
    parts = module.split(".")
    return FLOORS["__init__" if len(parts) == 1 else parts[1]]


GRAPH = {module: _imports(path) - {module} for module, path in MODULES.items()}


def test_every_module_has_a_floor():
    unknown = sorted({m.split(".")[1] for m in MODULES if "." in m} - set(FLOORS))
    assert not unknown, f"modules without a floor in tests/test_layout.py: {unknown}"


FRONT_DOOR = ("neural_ras", "neural_ras.api")
"""The package's lazy ``__getattr__`` lends it the front door's names: the one import that goes up."""


def test_imports_only_go_down():
    upward = [
        f"{module} (floor {_floor(module)}) imports {target} (floor {_floor(target)})"
        for module, targets in GRAPH.items()
        for target in sorted(targets)
        if _floor(target) > _floor(module) and (module, target) != FRONT_DOOR
    ]
    assert not upward, "\n".join(upward)


def test_command_line_and_workflows_are_imported_only_from_above():
    wrong = [
        f"{module} imports {target}"
        for module, targets in GRAPH.items()
        for target in targets
        if (target.startswith("neural_ras.cli") and not module.startswith("neural_ras.cli"))
        or (target.startswith("neural_ras.workflows") and _floor(module) < FLOORS["workflows"])
        or (target == "neural_ras.api" and module != "neural_ras")
    ]
    assert not wrong, "\n".join(wrong)
    assert "neural_ras.api" in GRAPH["neural_ras"], "the package lends the front door's names"


def test_no_import_cycle():
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(module: str) -> None:
        state[module] = 1
        stack.append(module)
        for target in sorted(GRAPH[module]):
            if state.get(target) == 1:
                cycle = [*stack[stack.index(target):], target]
                pytest.fail("import cycle: " + " -> ".join(cycle))
            if target not in state:
                visit(target)
        stack.pop()
        state[module] = 2

    for module in sorted(GRAPH):
        if module not in state:
            visit(module)


def test_the_walk_finds_known_edges():
    """The walk itself works: the ground truth imports the grid solver, the CLI imports workflows."""
    assert "neural_ras.grid.solver" in GRAPH["neural_ras.ground_truth"]
    assert "neural_ras.workflows.grid" in GRAPH["neural_ras.cli.grid"]
    assert _floor("neural_ras.cli.grid") > _floor("neural_ras.workflows.grid") > _floor("neural_ras.propagation")


@pytest.mark.parametrize("module", sorted(MODULES))
def test_modules_and_functions_stay_small(module):
    path = MODULES[module]
    source = path.read_text()
    lines = len(source.splitlines())
    assert lines <= MAX_MODULE_LINES, f"{path} has {lines} lines (at most {MAX_MODULE_LINES}): split it"
    long = [
        f"{node.name} ({node.end_lineno - node.lineno + 1} lines)"
        for node in ast.walk(ast.parse(source))
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef))
        and node.end_lineno - node.lineno + 1 > MAX_FUNCTION_LINES
    ]
    assert not long, f"{path}: functions over {MAX_FUNCTION_LINES} lines: {long}"


ENV_WRITE = re.compile(r"os\.environ\[[^]]+\]\s*=[^=]|os\.environ\.(setdefault|update|pop)\(|os\.putenv\(")


def test_the_library_writes_no_environment_variable():
    """Only the command line sets up its process (``cli/runtime.py``); the library takes a Runtime instead."""
    writers = [module for module, path in MODULES.items()
               if not module.startswith("neural_ras.cli") and ENV_WRITE.search(path.read_text())]
    assert not writers, writers
    assert ENV_WRITE.search((PACKAGE / "cli" / "runtime.py").read_text()), "the check must see the tool's write"
