"""sim_xarm7 has no import cycles: tasks and their experts meet only in `sim_xarm7.modes` and the
expert registry, so either side can change (or be imported alone) without the other.

The graph is read from the source with `ast`: every import statement counts, inside functions and
`if TYPE_CHECKING:` blocks too, and a package `__init__` that imports its modules through
`pkgutil.iter_modules` (the task and expert registries) has an edge to each of them. Python's
implicit import of a module's parent package is not an edge: a registry `__init__` importing its
own modules is the intended pattern, and a cycle through it would show as an explicit edge back.
"""

import ast
import importlib
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[1]


def module_name(path: Path, root: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def import_graph(package_dir: Path) -> dict[str, set[str]]:
    """module -> modules of the same top-level package it imports (see the module docstring)."""
    root = package_dir.parent
    paths = {module_name(p, root): p for p in sorted(package_dir.rglob("*.py"))}
    top = package_dir.name
    graph: dict[str, set[str]] = {name: set() for name in paths}
    for name, path in paths.items():
        tree = ast.parse(path.read_text(), filename=str(path))
        is_package = path.name == "__init__.py"
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:  # relative: resolve against this module's package
                    base = name.split(".") if is_package else name.split(".")[:-1]
                    base = base[: len(base) - node.level + 1]
                    source = ".".join(base + ([node.module] if node.module else []))
                else:
                    source = node.module or ""
                # `from pkg import mod` imports the module pkg.mod when there is one.
                targets = [
                    f"{source}.{alias.name}" if f"{source}.{alias.name}" in paths else source
                    for alias in node.names
                ]
            elif (
                is_package
                and isinstance(node, ast.Call)
                and ast.unparse(node.func) == "pkgutil.iter_modules"
            ):
                targets = [m for m in paths if m.rpartition(".")[0] == name]
            else:
                continue
            for target in targets:
                if target.split(".")[0] == top and target != name:
                    # `import a.b.c` of a name that is not a module: its longest module prefix.
                    while target not in paths and "." in target:
                        target = target.rpartition(".")[0]
                    if target in paths and target != name:
                        graph[name].add(target)
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import cycle as [a, b, ..., a], or None when the graph is acyclic."""
    state: dict[str, int] = {}  # 1 = on the current path, 2 = finished
    path: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        path.append(node)
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                return [*path[path.index(nxt) :], nxt]
            if nxt not in state and (cycle := visit(nxt)):
                return cycle
        path.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state and (cycle := visit(node)):
            return cycle
    return None


def test_sim_xarm7_import_graph_is_acyclic():
    graph = import_graph(ROOT / "sim_xarm7")
    # The reader sees the edges that matter: plain, TYPE_CHECKING-only and registry imports.
    assert "sim_xarm7.tasks" in graph["sim_xarm7.env"]
    assert "sim_xarm7.env" in graph["sim_xarm7.experts.waypoints"]  # under TYPE_CHECKING
    assert "sim_xarm7.tasks.put_fruit" in graph["sim_xarm7.tasks"]  # pkgutil registry
    assert "sim_xarm7.experts.fold_towel" in graph["sim_xarm7.experts"]
    assert find_cycle(graph) is None, f"import cycle: {' -> '.join(find_cycle(graph))}"


def test_tasks_do_not_import_experts():
    graph = import_graph(ROOT / "sim_xarm7")
    for module, imports in graph.items():
        if module.startswith("sim_xarm7.tasks"):
            assert not {m for m in imports if m.startswith("sim_xarm7.experts")}, module


def test_the_cycle_check_catches_lazy_and_type_checking_cycles(tmp_path):
    package = tmp_path / "pkg"
    (package / "sub").mkdir(parents=True)
    (package / "__init__.py").write_text("")
    (package / "sub" / "__init__.py").write_text(
        "import importlib, pkgutil\nfor m in pkgutil.iter_modules(__path__):\n    pass\n"
    )
    (package / "sub" / "a.py").write_text(
        "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from pkg.b import B\n"
    )
    (package / "b.py").write_text("def f():\n    from pkg.sub import a\n")
    assert find_cycle(import_graph(package)) == ["pkg.b", "pkg.sub.a", "pkg.b"]
    (package / "b.py").write_text("X = 1\n")
    (package / "c.py").write_text("from pkg import sub\n")
    (package / "sub" / "a.py").write_text("from .. import c\n")  # via the registry __init__
    assert find_cycle(import_graph(package)) == ["pkg.c", "pkg.sub", "pkg.sub.a", "pkg.c"]


@pytest.mark.parametrize(
    "module",
    sorted(
        name
        for name in import_graph(ROOT / "sim_xarm7")
        if name != "sim_xarm7.lerobot_env"  # imports lerobot; tests/test_lerobot_env.py covers it
    ),
)
def test_every_sim_module_imports(module):
    importlib.import_module(module)
