"""The code's layers, read from the source with ``ast`` (every import, lazy ones inside functions too): no
import cycle between app modules, and no module imports a layer above its own (the engine knows nothing of
the database or the web; services never reach into routes; inference never imports training). Inside the
core, the risk logic imports no inference, database or web code; the map engine (``app.maps``) works on stored
files and the fields of the records it is handed, importing neither the ORM nor the database layer; and no app
module imports bench/."""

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
    ("maps", ("app.maps",)),
    ("services", ("app.services", "app.reporting")),
    ("jobs", ("app.jobs",)),
    ("web", ("app.deps", "app.security", "app.request_body", "app.error_pages", "app.routes")),
    ("entry", ("app.main", "app.cli")),
]
"""Bottom to top; a module may import its own layer and those below."""


def module_name(path: Path) -> str:
    parts = path.relative_to(APP.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


RISK_MAY_IMPORT = ("app.risk", "app.errors", "app.vocabulary")
"""The app modules the risk logic (``app.risk``) may import: itself and the core's base."""
NOT_IN_RISK = {"onnxruntime", "torch", "transformers", "onnx", "sqlalchemy", "alembic", "psycopg", "fastapi",
               "starlette", "uvicorn", "httpx", "jinja2", "celery", "redis", "weasyprint", "av"}
"""Packages of inference, the database, the web, jobs and media that ``app.risk`` never imports (it works on
numpy arrays: OpenCV and matplotlib for the arrays and their plots, casex for the critical area)."""


def within(module: str, prefixes: tuple[str, ...]) -> bool:
    return any(module == p or module.startswith(p + ".") for p in prefixes)


def layer(module: str) -> int:
    for rank, (_, prefixes) in enumerate(LAYERS):
        if within(module, prefixes):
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


def top_packages(path: Path) -> set[str]:
    """The top-level packages ``path`` imports by absolute name (``import a.b`` and ``from a.b import c``: a)."""
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.add(node.module.split(".")[0])
    return found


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


def foreign_imports(package: str, may_import: tuple[str, ...], not_in: set[str]) -> tuple[list[str], list[str]]:
    """(the app modules ``package`` (``app.<name>``) imports beyond ``may_import``, the packages of ``not_in`` it
    imports)."""
    from_app = sorted(f"{m} imports {d}" for m, deps in imports().items() if within(m, (package,))
                      for d in deps if not within(d, may_import))
    packages = sorted(f"{module_name(p)} imports {name}" for p in (APP / package.split(".")[1]).rglob("*.py")
                      for name in top_packages(p) & not_in)
    return from_app, packages


def test_risk_imports_no_inference_database_or_web():
    assert foreign_imports("app.risk", RISK_MAY_IMPORT, NOT_IN_RISK) == ([], [])


def test_no_app_module_imports_bench():
    assert sorted(module_name(p) for p in APP.rglob("*.py") if "bench" in top_packages(p)) == []


MAPS_MAY_IMPORT = ("app.maps", "app.risk", "app.ml", "app.storage", "app.imaging", "app.errors", "app.vocabulary")
"""The app modules the map engine may import: the core it draws with; not the data layer (``app.models``,
``app.db``): it names the fields it reads of the rows it is handed (``app.maps.records``), not their classes."""
NOT_IN_MAPS = {"sqlalchemy", "alembic", "psycopg", "fastapi", "starlette", "uvicorn", "httpx", "jinja2", "celery"}


def test_maps_imports_no_services_database_or_web():
    assert foreign_imports("app.maps", MAPS_MAY_IMPORT, NOT_IN_MAPS) == ([], [])
