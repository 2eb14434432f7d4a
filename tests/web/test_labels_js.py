"""The editor's DOM-free modules (label map, history, tools, PNG encoder) under ``node --test``."""

from __future__ import annotations

import subprocess
from pathlib import Path

from tests.conftest import need_program

JS_TESTS = sorted((Path(__file__).parent / "js").glob("editor_*.test.mjs"))


def test_editor_modules():
    assert JS_TESTS
    out = subprocess.run([need_program("node"), "--test", *map(str, JS_TESTS)], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stdout + out.stderr
