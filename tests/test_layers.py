"""The import graph: layers import only downward, and no module imports itself back through others.

Every import counts, lazy ones inside functions included. A module may import its own package's modules and any
module of a lower layer (``LAYERS``, bottom first); never one of its own layer's other packages or a higher one.
"""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

from conftest import PROJECT_ROOT

LAYERS: tuple[tuple[str, ...], ...] = (
    ("errors",),
    ("geometry", "config", "files"),
    ("types", "figure"),
    ("sources",),
    ("stream",),
    ("synth", "appearance"),
    ("tracking", "keyshot", "policy"),
    ("selectors",),
    ("odometry", "reconstruction", "capture"),
    ("evaluation",),
    ("training", "export", "frames"),
    ("commands",),
    ("demo", "api"),
    ("cli", "keyshot_torch"),
)
"""Bottom first. Names are the top-level packages ``training`` and ``export`` and, inside ``keyshot_torch``, its
first-level modules and sub-packages; ``keyshot_torch`` itself is the package's ``__init__`` (the public API)."""

PACKAGES = ("keyshot_torch", "training", "export")


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(PROJECT_ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _imports(path: Path) -> set[str]:
    """Every module of the project that ``path`` imports, as dotted names (relative imports resolved)."""
    name = _module_name(path)
    package = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.ImportFrom):
            base = package[:len(package) - node.level + 1] if node.level else []
            target = ".".join(base + ([node.module] if node.module else []))
            found.update(f"{target}.{alias.name}" if not node.module else target for alias in node.names)
        elif isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
    return {m for m in found if m.split(".")[0] in PACKAGES}


def _unit(module: str) -> str:
    """The layer unit of a dotted module name (see ``LAYERS``)."""
    parts = module.split(".")
    if parts[0] != "keyshot_torch":
        return parts[0]
    return parts[1] if len(parts) > 1 else "keyshot_torch"


RANK = {unit: rank for rank, units in enumerate(LAYERS) for unit in units}


def _graph() -> dict[str, set[str]]:
    files = [p for package in PACKAGES for p in (PROJECT_ROOT / package).rglob("*.py")]
    return {_module_name(p): _imports(p) for p in files}


def layer_violations(graph: dict[str, set[str]]) -> list[str]:
    """``"a -> b"`` for every import of ``graph`` that runs sideways or upward between layer units."""
    bad = []
    for module, targets in sorted(graph.items()):
        for target in sorted(targets):
            here, there = _unit(module), _unit(target)
            if here == there:
                continue
            if here not in RANK or there not in RANK:
                bad.append(f"{module} -> {target} (unit {here if here not in RANK else there} has no layer)")
            elif RANK[there] >= RANK[here]:
                bad.append(f"{module} -> {target}")
    return bad


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Import cycles between modules (a module importing ``pkg.mod`` depends on ``pkg.mod`` or, when that is a
    name inside ``pkg``, on ``pkg``)."""
    def resolve(target: str) -> str | None:
        while target and target not in graph:
            target = target.rpartition(".")[0]
        return target or None

    edges = {m: {r for t in ts if (r := resolve(t)) and r != m} for m, ts in graph.items()}
    # a package's __init__ is loaded before its submodules: that edge is no cycle of the code's making
    edges = {m: {t for t in ts if not m.startswith(t + ".")} for m, ts in edges.items()}
    found, state = [], {}

    def visit(node: str, stack: list[str]) -> None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(edges[node]):
            if state.get(nxt) == 1:
                found.append(stack[stack.index(nxt):] + [nxt])
            elif nxt not in state:
                visit(nxt, stack)
        stack.pop()
        state[node] = 2

    for node in sorted(edges):
        if node not in state:
            visit(node, [])
    return found


def test_every_unit_has_a_layer():
    units = {_unit(m) for m in _graph()}
    assert units <= set(RANK), f"add these to LAYERS: {sorted(units - set(RANK))}"


def test_layers_import_only_downward():
    assert layer_violations(_graph()) == []


def test_no_import_cycles():
    assert cycles(_graph()) == []


@pytest.mark.parametrize("module, added, expected", [
    ("keyshot_torch.evaluation.selection", "keyshot_torch.commands.video", "upward"),
    ("keyshot_torch.synth.generate", "keyshot_torch.appearance.motion", "sideways"),
    ("keyshot_torch.sources.euroc", "training.run", "upward"),
])
def test_the_check_catches_an_upward_or_sideways_import(module, added, expected):
    graph = _graph()
    graph[module] = graph[module] | {added}
    assert f"{module} -> {added}" in layer_violations(graph), expected


def test_the_cycle_check_catches_a_cycle():
    graph = _graph()
    graph["keyshot_torch.errors"] = graph["keyshot_torch.errors"] | {"keyshot_torch.config"}
    assert any("keyshot_torch.errors" in c and "keyshot_torch.config" in c for c in cycles(graph))
