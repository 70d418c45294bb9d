"""The core's packages import each other in layers: no cycle, whether an import sits at the top
of a module or inside a function (a deferred import still ties the two packages together)."""

import ast
from collections import defaultdict
from pathlib import Path

import sepsis_rl

CORE = Path(sepsis_rl.__file__).parent


def package_imports(root: Path) -> dict[str, set[str]]:
    """Each core package (or top-level module) -> the other core packages its modules import."""
    graph: dict[str, set[str]] = defaultdict(set)
    for path in root.rglob("*.py"):
        parts = path.relative_to(root).with_suffix("").parts
        package = parts[0]
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                modules = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                modules = [node.module, *(f"{node.module}.{alias.name}" for alias in node.names)]
            else:
                continue
            for module in modules:
                names = module.split(".")
                if names[0] == "sepsis_rl" and len(names) > 1 and names[1] != package:
                    graph[package].add(names[1])
        graph.setdefault(package, set())
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of the graph as [a, b, ..., a], or None."""
    state: dict[str, str] = {}
    path: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = "open"
        path.append(node)
        for target in sorted(graph.get(node, ())):
            if state.get(target) == "open":
                return path[path.index(target) :] + [target]
            if target not in state and (cycle := visit(target)):
                return cycle
        state[node] = "done"
        path.pop()
        return None

    for node in sorted(graph):
        if node not in state and (cycle := visit(node)):
            return cycle
    return None


def test_find_cycle_sees_a_cycle_and_its_absence():
    assert find_cycle({"cohort": {"features"}, "features": {"data"}, "data": set()}) is None
    assert find_cycle({"cohort": {"features"}, "features": {"data", "cohort"}, "data": set()}) == [
        "cohort",
        "features",
        "cohort",
    ]


def test_the_core_packages_import_each_other_without_a_cycle():
    graph = package_imports(CORE)
    assert {"data", "cohort", "features", "policy", "evaluation", "reward"} <= set(graph)
    assert find_cycle(graph) is None, " -> ".join(find_cycle(graph))


def test_the_data_layer_sits_below_cohort_and_features():
    graph = package_imports(CORE)
    assert "data" in graph["cohort"] and "data" in graph["features"]
    assert not graph["data"] & {"cohort", "features", "policy", "evaluation"}
