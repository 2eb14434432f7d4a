"""The code's layers, read from the source with ``ast`` (every import, lazy ones inside functions too): no
import cycle between app modules, and no module imports a layer above its own (the engine knows nothing of
the database or the web; services never reach into routes; inference never imports training)."""

from __future__ import annotations

import ast
from pathlib import Path

APP = Path(__file__).resolve().parents[1] / "app"

LAYERS = [
    ("core", ("app.errors", "app.vocabulary", "app.risk", "app.imaging", "app.storage", "app.ml", "app.weights",
              "app.config", "app.video", "app.geo",
              "app.prediction", "app.evaluation")),
    ("training", ("app.training",)),
    ("data", ("app.db", "app.models", "app.schemas", "app.policy")),
    ("services", ("app.services", "app.reporting")),
    ("jobs", ("app.jobs",)),
    ("web", ("app.deps", "app.security", "app.request_body", "app.error_pages", "app.routes")),
    ("entry", ("app.main", "app.cli")),
]
"""Bottom to top; a module may import its own layer and those below."""


def module_name(path: Path) -> str:
    parts = path.relative_to(APP.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def layer(module: str) -> int:
    for rank, (_, prefixes) in enumerate(LAYERS):
        if any(module == p or module.startswith(p + ".") for p in prefixes):
            return rank
    return -1 if module == "app" else 99


def imports() -> dict[str, set[str]]:
    """app module -> the app modules it imports (``from app.x import y`` names module app.x.y when it exists)."""
    modules = {module_name(p): p for p in APP.rglob("*.py")}
    graph: dict[str, set[str]] = {}
    for name, path in modules.items():
        found: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                found |= {a.name for a in node.names if a.name.startswith("app.")}
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0 and \
                    (node.module == "app" or node.module.startswith("app.")):
                for a in node.names:
                    sub = f"{node.module}.{a.name}"
                    found.add(sub if sub in modules else node.module)
        graph[name] = {m for m in found if m in modules and m != name and m != "app"}
    return graph


def test_every_app_module_has_a_layer():
    assert [m for m in imports() if layer(m) == 99] == []


def test_no_upward_import():
    upward = sorted(f"{m} ({LAYERS[layer(m)][0]}) imports {d} ({LAYERS[layer(d)][0]})"
                    for m, deps in imports().items() for d in deps if layer(d) > layer(m))
    assert upward == []


def test_no_import_cycle():
    graph, cycles, state = imports(), [], {}

    def visit(node: str, stack: list[str]) -> None:
        state[node] = "open"
        for dep in sorted(graph[node]):
            if state.get(dep) == "open":
                cycles.append(" -> ".join(stack[stack.index(dep):] + [node, dep]) if dep in stack
                              else f"{node} -> {dep}")
            elif dep not in state:
                visit(dep, [*stack, node])
        state[node] = "done"

    for module in sorted(graph):
        if module not in state:
            visit(module, [])
    assert cycles == []
