"""Rules the browser's ES modules share with the server are kept in step (docs/architecture.md, "Shared rules"):
the fixtures under tests/fixtures/parity are what the Python functions give now (tests/parity.py writes them),
and the JS functions give the same (tests/web/js/parity.test.mjs under ``node --test``)."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest

from tests import parity
from tests.conftest import need_program

JS_TEST = Path(__file__).parents[1] / "web" / "js" / "parity.test.mjs"


@pytest.mark.parametrize("name", sorted(parity.BUILDERS))
def test_fixture_is_what_python_gives(name):
    path = parity.FIXTURES / f"{name}.json"
    assert path.exists(), f"{path} missing: run .venv/bin/python -m tests.parity"
    stored = json.loads(path.read_text(encoding="utf-8"))
    assert stored == parity.build(name), (f"{path.name} no longer matches the Python functions: rewrite it with "
                                          ".venv/bin/python -m tests.parity and make the JS agree")


def test_every_fixture_is_checked_by_the_js_test():
    assert {p.stem for p in parity.FIXTURES.glob("*.json")} == set(parity.BUILDERS)
    source = JS_TEST.read_text(encoding="utf-8")
    for name in parity.BUILDERS:
        assert f'fixture("{name}")' in source, f"{JS_TEST.name} does not check {name}.json"


def test_the_fixtures_exercise_both_outcomes():
    cases = parity.build("risk_table_entries")["cases"]
    assert any("error" not in c for c in cases) and sum("error" in c for c in cases) >= 20
    assert {c["kind"] for c in parity.build("data_pngs")["cases"]} == {"grey", "superpixels", "grabcut", "diff"}
    assert any(c["diff"] for c in parity.build("table_diff")["cases"])


def test_js_gives_what_python_gives():
    out = subprocess.run([need_program("node"), "--test", str(JS_TEST)], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stdout + out.stderr
