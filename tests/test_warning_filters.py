"""The server's code never swaps the process's warning filters. ``warnings.catch_warnings()`` saves and restores
one list shared by every thread (before Python 3.14), so a ``simplefilter("error")`` in one request turned a
harmless PendingDeprecationWarning in another request's thread into an exception (a flaky 500 on the flight risk
mosaic). Only the training code, run from the command line on one thread, may use it."""

from __future__ import annotations

import ast
from pathlib import Path

APP = Path(__file__).resolve().parents[1] / "app"
MAY_SWAP = ("training",)


def swaps(path: Path) -> list[int]:
    """Lines of ``path`` that call ``warnings.catch_warnings`` or ``warnings.simplefilter``."""
    return [node.lineno for node in ast.walk(ast.parse(path.read_text()))
            if isinstance(node, ast.Attribute) and node.attr in ("catch_warnings", "simplefilter")
            and isinstance(node.value, ast.Name) and node.value.id == "warnings"]


def test_no_server_module_swaps_the_warning_filters():
    found = {str(p.relative_to(APP)): lines for p in APP.rglob("*.py")
             if p.relative_to(APP).parts[0] not in MAY_SWAP and (lines := swaps(p))}
    assert found == {}


def test_the_check_sees_a_swap(tmp_path):
    probe = tmp_path / "probe.py"
    probe.write_text("import warnings\nwith warnings.catch_warnings():\n    warnings.simplefilter('error')\n")
    assert swaps(probe) == [2, 3]
