"""The house rules that the source itself can show, checked with `ast` on every module (nothing is imported).

One test per rule:
- only common/transport/bus.py imports zenoh;
- nothing in common/ imports services/, experiments/, deploy/ or app/;
- no module over 600 lines;
- no import cycles between the modules of app/, common/, services/, experiments/, deploy/ and bench/
  (every import statement counts, those inside functions too: they only defer a cycle to the first call).
"""

from __future__ import annotations

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("app", "common", "services", "experiments", "deploy", "bench")
MAX_MODULE_LINES = 600


def repo_modules() -> dict[str, Path]:
    """Dotted module name -> file, for every module of PACKAGES (a package is its __init__.py)."""
    modules = {}
    for package in PACKAGES:
        for path in sorted((REPO / package).rglob("*.py")):
            parts = path.relative_to(REPO).with_suffix("").parts
            modules[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return modules


def _imports(module: str, path: Path, modules: dict[str, Path]):
    """(imported repo module, line) for every import statement of a module, relative imports resolved."""
    package = module.split(".") if path.name == "__init__.py" else module.split(".")[:-1]
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                base = ".".join(package[:len(package) - node.level + 1] + ([base] if base else []))
            # `from a.b import c` imports the module a.b.c when there is one, else a name from a.b.
            names = [f"{base}.{alias.name}" if f"{base}.{alias.name}" in modules else base for alias in node.names]
        else:
            continue
        for name in names:
            parts = name.split(".")
            # The longest prefix that is a repo module; imports from outside the repo (numpy, rerun) match none.
            target = next((".".join(parts[:n]) for n in range(len(parts), 0, -1) if ".".join(parts[:n]) in modules), None)
            if target is not None and target != module:
                yield target, node.lineno


def import_graph(modules: dict[str, Path]) -> dict[str, dict[str, int]]:
    """module -> {imported repo module: line of its first import}."""
    graph: dict[str, dict[str, int]] = {}
    for module, path in modules.items():
        edges = graph.setdefault(module, {})
        for target, line in _imports(module, path, modules):
            edges.setdefault(target, line)
    return graph


def strongly_connected_components(graph: dict[str, dict[str, int]]) -> list[set[str]]:
    """Tarjan's algorithm (iterative): every set of modules that import each other, directly or not."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components: list[set[str]] = []
    for root in graph:
        if root in index:
            continue
        work = [(root, iter(graph[root]))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = len(index)
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(graph[child])))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                component = set()
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.add(member)
                    if member == node:
                        break
                components.append(component)
    return components


def describe_cycle(graph: dict[str, dict[str, int]], component: set[str], modules: dict[str, Path]) -> str:
    """One cycle through a component, each step with the file and line of its import."""
    start = min(component)
    # Breadth-first from start back to start, inside the component: the shortest such cycle.
    previous: dict[str, str] = {}
    frontier = [start]
    while frontier and start not in previous:
        next_frontier = []
        for node in frontier:
            for child in graph[node]:
                if child in component and child not in previous:
                    previous[child] = node
                    next_frontier.append(child)
        frontier = next_frontier
    path = [start]
    while len(path) == 1 or path[-1] != start:
        path.append(previous[path[-1]])
    path.reverse()
    steps = [f"{a} -> {b}  ({modules[a].relative_to(REPO)}:{graph[a][b]})" for a, b in zip(path, path[1:])]
    return f"cycle among {sorted(component)}:\n    " + "\n    ".join(steps)


def test_no_import_cycles():
    modules = repo_modules()
    graph = import_graph(modules)
    cycles = [c for c in strongly_connected_components(graph) if len(c) > 1]
    assert not cycles, "import cycles:\n" + "\n".join(describe_cycle(graph, c, modules) for c in cycles)


def test_common_imports_nothing_above_it():
    modules = repo_modules()
    graph = import_graph(modules)
    upward = [f"{module} -> {target}  ({modules[module].relative_to(REPO)}:{line})"
              for module, edges in graph.items() if module.split(".")[0] == "common"
              for target, line in edges.items() if target.split(".")[0] in ("services", "experiments", "deploy", "app")]
    assert not upward, "common/ imports a layer above it:\n" + "\n".join(upward)


def test_no_module_over_the_size_limit():
    long = {str(path.relative_to(REPO)): n for path in repo_modules().values()
            if (n := len(path.read_text().splitlines())) > MAX_MODULE_LINES}
    assert not long, f"modules over {MAX_MODULE_LINES} lines (split them by responsibility): {long}"


def test_only_the_bus_imports_zenoh():
    modules = repo_modules()
    assert len(modules) > 50, "the packages were not found"
    importers = []
    for path in modules.values():
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                [node.module or ""] if isinstance(node, ast.ImportFrom) and node.level == 0 else []
            if any(n == "zenoh" or n.startswith("zenoh.") for n in names):
                importers.append(str(path.relative_to(REPO)))
                break
    assert sorted(importers) == ["common/transport/bus.py"]
