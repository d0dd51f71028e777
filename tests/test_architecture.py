"""The house's rules that the import graph shows, read from the source with ast (one test per rule)."""

from __future__ import annotations

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("app", "common", "services", "experiments", "deploy", "bench")


def _modules() -> list[Path]:
    return sorted(p for package in PACKAGES for p in (REPO / package).rglob("*.py"))


def _imported(path: Path) -> set[str]:
    """Every module an import statement of the file names (absolute names; relative imports as written)."""
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return names


def test_only_the_bus_imports_zenoh():
    assert len(_modules()) > 50, "the packages were not found"
    importers = sorted(str(p.relative_to(REPO)) for p in _modules()
                       if any(name == "zenoh" or name.startswith("zenoh.") for name in _imported(p)))
    assert importers == ["common/transport/bus.py"]
