"""The package's layout: no import cycles, and every layer imports only from the layers below it.

Layers, bottom up: ``metareg.core`` (the paper's model, losses, metrics, baselines), ``metareg.data``
and ``metareg.engine`` (batching, training, evaluation, checkpoints), then the clients at the top
level of ``metareg`` (cli, register, reproduce, bench, notebooks, viz, ...). The graph is read
from the source with :mod:`ast`, not by importing: every ``import`` counts, at module level or
inside a function, with relative imports resolved. Code handed to a child process as a string is
not an import of this process and is not an edge.
"""

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "metareg"


def _modules() -> dict[str, tuple[Path, bool]]:
    """Dotted module name -> (file, is a package's __init__)."""
    modules = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
        is_package = parts[-1] == "__init__"
        if is_package:
            parts.pop()
        modules[".".join(parts)] = (path, is_package)
    return modules


def _absolute(node: ast.ImportFrom, module: str, is_package: bool) -> str:
    """The absolute module name a ``from ... import`` reads from."""
    if node.level == 0:
        return node.module
    base = module.split(".") if is_package else module.split(".")[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def _ancestors(name: str) -> list[str]:
    parts = name.split(".")
    return [".".join(parts[:i]) for i in range(1, len(parts))]


def import_graph() -> dict[str, set[str]]:
    """Module -> the package modules it imports (anywhere in its source).

    ``from a.b import c`` is an edge to ``a.b.c`` when that is a module, else to ``a.b``; importing
    ``a.b`` also runs the packages above it, so those are edges too, except the importer's own
    ancestors (already being imported when it runs).
    """
    modules = _modules()
    graph = {}
    for module, (path, is_package) in modules.items():
        targets = set()
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            if isinstance(node, ast.Import):
                targets.update(alias.name for alias in node.names)
            elif isinstance(node, ast.ImportFrom):
                source = _absolute(node, module, is_package)
                for alias in node.names:
                    sub = f"{source}.{alias.name}"
                    targets.add(sub if sub in modules else source)
        own = set(_ancestors(module)) | ({module} if is_package else set())
        edges = set()
        for target in targets:
            if target in modules:
                edges.add(target)
                edges.update(a for a in _ancestors(target) if a in modules and a not in own)
        edges.discard(module)
        graph[module] = edges
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import cycle as [a, b, ..., a], or None (depth-first search, three colours)."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    path: list[str] = []

    def visit(node):
        state[node] = 1
        path.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return path[path.index(nxt) :] + [nxt]
            if nxt not in state:
                found = visit(nxt)
                if found:
                    return found
        path.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state:
            found = visit(node)
            if found:
                return found
    return None


def _layer(module: str) -> str:
    parts = module.split(".")
    if len(parts) > 1 and parts[1] in ("core", "data", "engine"):
        return parts[1]
    return "clients"  # metareg itself, cli, register, reproduce/, bench/, io, viz, ...


@pytest.fixture(scope="module")
def graph():
    return import_graph()


def test_the_graph_sees_function_level_and_relative_imports(graph):
    # Trainer.validate imports evaluate inside the method; train reads core.config with `..`.
    assert "metareg.engine.evaluate" in graph["metareg.engine.train"]
    assert "metareg.core.config" in graph["metareg.engine.train"]
    assert "metareg.core" in graph["metareg.engine.train"]  # the package above core.config
    assert "metareg.data.posed" in graph["metareg.data.named"]
    assert len(graph) > 30


def test_find_cycle_names_the_cycle():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set(), "c": {"a", "b"}}) is None


def test_no_import_cycles(graph):
    cycle = find_cycle(graph)
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


@pytest.mark.parametrize(
    ("layer", "allowed"),
    [
        ("core", {"core"}),
        ("engine", {"core", "engine", "data"}),
        # The ModelNet OFF path reads meshes with metareg.io, the readers register uses too.
        ("data", {"core", "data", "metareg.io"}),
    ],
)
def test_layers_import_only_from_below(graph, layer, allowed):
    wrong = sorted(
        f"{module} imports {target}"
        for module, targets in graph.items()
        if _layer(module) == layer
        for target in targets
        if target != "metareg" and _layer(target) not in allowed and target not in allowed
    )
    assert not wrong, f"metareg.{layer} reaches above its layer: " + "; ".join(wrong)


def test_the_file_readers_import_nothing_of_the_package(graph):
    # metareg.io sits under data/ as well as under the clients, so it must not reach up to either.
    assert graph["metareg.io"] == set()
