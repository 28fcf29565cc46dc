"""The library's shape: every import it needs is declared, the layers only import
downwards, no module imports another in a circle, the design's public names
resolve, no module is over 500 lines and no function over 60."""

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
# The layers, bottom first (the package docstring says what each holds). A
# module may import from its own layer and the ones below it.
LAYERS = ["core", "envs", "learning", "engine", "experiments", "analysis", "chapters"]
# The top: the command line and the short public names of DESIGN section 4.
TOP = {"__main__", "cli", "teaching", "dynamics", "surprise", "results"}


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


def _layer(module: str) -> int:
    """The layer of ``surprise_lib.<part>...``: its index in LAYERS, or the top."""
    part = module.split(".")[1]
    if part in TOP:
        return len(LAYERS)
    assert part in LAYERS, f"{module} is in no layer: put it in one of {LAYERS} or the top {TOP}"
    return LAYERS.index(part)


def upward_imports() -> list[str]:
    """Every import of a module from a higher layer, as "importer -> imported"."""
    modules = _modules()
    found = []
    for name, tree in modules.items():
        if name == "surprise_lib":  # the package's own __init__ registers the environments
            continue
        for imported in sorted(_imports(tree)):
            if imported in modules and imported != "surprise_lib":
                if _layer(imported) > _layer(name):
                    found.append(f"{name} -> {imported}")
    return found


def test_every_module_is_in_a_layer_and_imports_only_downwards() -> None:
    upward = upward_imports()
    assert not upward, "imports from a higher layer: " + "; ".join(upward)


def test_the_layer_check_sees_an_upward_import(monkeypatch) -> None:
    """A lazy import of the runner inside a learning module is found."""
    real = _modules

    def with_upward() -> dict[str, ast.Module]:
        modules = real()
        tree = ast.parse("def f():\n    from surprise_lib.experiments import runner\n")
        modules["surprise_lib.learning.trpo"].body.extend(tree.body)
        return modules

    monkeypatch.setattr(sys.modules[__name__], "_modules", with_upward)
    assert upward_imports() == [
        "surprise_lib.learning.trpo -> surprise_lib.experiments",
        "surprise_lib.learning.trpo -> surprise_lib.experiments.runner",
    ]


def test_the_designs_public_names_resolve() -> None:
    """DESIGN section 4's names keep working whatever the layout."""
    import gymnasium as gym

    import surprise_lib
    from surprise_lib import analysis, results, surprise, teaching
    from surprise_lib.dynamics import GaussianDynamics
    from surprise_lib.envs import HETEROGENEITY
    from surprise_lib.learning import dynamics

    assert GaussianDynamics is dynamics.GaussianDynamics
    assert set(HETEROGENEITY) >= {"mountaincar-power", "cartpole-xlimit", "cartpole-polemass",
                                  "halfcheetah-headangle"}  # fmt: skip
    for name in ("teacher_surprise", "student_surprise", "surprise_weight", "shaped_reward"):
        assert callable(getattr(surprise, name))
    for name in ("TeachingConfig", "run", "run_batch"):
        assert hasattr(teaching, name)
    assert callable(results.load) and callable(analysis.claims)
    assert "surprise_lib/SparseMountainCar-v0" in gym.registry and surprise_lib.__version__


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
        if count > 500:
            too_long.append(f"{name}: {count} lines")
        for node in ast.walk(tree):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                length = node.end_lineno - node.lineno + 1
                if length > 60:
                    too_long.append(f"{name}.{node.name}: {length} lines")
    assert not too_long, "over the limits (500 per module, 60 per function): " + "; ".join(too_long)
