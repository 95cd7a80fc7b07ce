"""dsbench's modules import each other one way: no circles, not even through function-level imports."""

import ast
from pathlib import Path

import dsbench

PACKAGE = Path(dsbench.__file__).parent


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def import_graph() -> dict[str, set[str]]:
    """module -> the dsbench modules it imports anywhere in its source (lazy imports included)."""
    modules = {_module_name(p): p for p in PACKAGE.rglob("*.py")}
    graph = {}
    for name, path in modules.items():
        deps = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                deps.update(a.name for a in node.names)
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                for a in node.names:
                    if a.name == "__version__":  # a constant of the package, not its imports
                        continue
                    full = f"{node.module}.{a.name}"
                    deps.add(full if full in modules else node.module)
        graph[name] = {d for d in deps if d in modules and d != name}
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on_stack, found = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_cycle_finder_finds_a_circle():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def test_runner_executors_and_plugins_registry_import_one_way():
    graph = import_graph()
    assert "dsbench.worker" in graph["dsbench.executors.local"] and "dsbench.plugins" in graph["dsbench.registry"]
    one_way = {"dsbench.runner", "dsbench.worker", "dsbench.executors", "dsbench.executors.local",
               "dsbench.executors.inline", "dsbench.executors.ray", "dsbench.plugins", "dsbench.registry"}
    assert [c for c in cycles(graph) if one_way & set(c)] == []


def test_no_import_circles_in_dsbench():
    graph = import_graph()
    found = cycles(graph)
    assert not found, "import circles: " + "; ".join(
        ", ".join(f"{m} -> {sorted(graph[m] & set(c))}" for m in c) for c in found)
