"""The library's shape: every import it needs is declared, no module imports
another in a circle, no module is over 400 lines and no function over 60."""

from __future__ import annotations

import ast
import sys
import tomllib
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
LIBRARY = REPO / "surprise_lib"
# Import names whose distribution is named otherwise.
DISTRIBUTIONS = {"PIL": "pillow", "sb3_contrib": "sb3-contrib",
                 "stable_baselines3": "stable-baselines3"}  # fmt: skip


def _modules() -> dict[str, ast.Module]:
    out = {}
    for path in sorted(LIBRARY.rglob("*.py")):
        name = ".".join(path.relative_to(REPO).with_suffix("").parts).removesuffix(".__init__")
        out[name] = ast.parse(path.read_text(encoding="utf8"))
    return out


def _imports(tree: ast.Module) -> set[str]:
    """Absolute modules imported anywhere in ``tree`` (function-level ones too)."""
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            found.add(node.module)
            found.update(f"{node.module}.{a.name}" for a in node.names)
    return found


def test_every_third_party_import_is_a_declared_dependency() -> None:
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    declared = set(project["dependencies"])
    for extra in project.get("optional-dependencies", {}).values():
        declared.update(extra)
    needed = {
        DISTRIBUTIONS.get(top, top)
        for tree in _modules().values()
        for top in {name.split(".")[0] for name in _imports(tree)}
        if top not in sys.stdlib_module_names and top != "surprise_lib"
    }
    assert needed <= declared, f"imported but not in pyproject.toml: {sorted(needed - declared)}"


def test_no_import_circle() -> None:
    modules = _modules()
    graph = {
        name: {m for m in _imports(tree) if m in modules and m != name}
        for name, tree in modules.items()
    }
    # Importing a package runs its __init__, which is not a circle of its own.
    graph = {k: {m for m in v if not k.startswith(m + ".")} for k, v in graph.items()}
    state: dict[str, int] = {}

    def visit(node: str, path: list[str]) -> None:
        state[node] = 1
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                cycle = path[path.index(nxt) :] + [nxt]
                raise AssertionError("import circle: " + " -> ".join(cycle))
            if nxt not in state:
                visit(nxt, [*path, nxt])
        state[node] = 2

    for name in sorted(graph):
        if name not in state:
            visit(name, [name])


def test_modules_and_functions_stay_small() -> None:
    too_long = []
    for name, tree in _modules().items():
        lines = (REPO / Path(*name.split("."))).with_suffix(".py")
        path = lines if lines.exists() else REPO / Path(*name.split(".")) / "__init__.py"
        count = len(path.read_text(encoding="utf8").splitlines())
        if count > 400:
            too_long.append(f"{name}: {count} lines")
        for node in ast.walk(tree):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                length = node.end_lineno - node.lineno + 1
                if length > 60:
                    too_long.append(f"{name}.{node.name}: {length} lines")
    assert not too_long, "over the limits (400 per module, 60 per function): " + "; ".join(too_long)
