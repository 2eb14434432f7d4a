"""Runs the DOM-free ES modules' unit tests (tests/web/js/*.test.mjs) with ``node --test``."""

from __future__ import annotations

import subprocess
from pathlib import Path

from tests.conftest import need_program

JS_TESTS = sorted((Path(__file__).parent / "js").glob("*.test.mjs"))


def test_js_modules():
    out = subprocess.run([need_program("node"), "--test", *map(str, JS_TESTS)], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stdout + out.stderr
