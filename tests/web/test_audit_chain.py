"""The audit trail as a hash chain: intact after real use; a changed byte, a removed row and a cut-off tail are
each found by `groundrisk audit verify` and by the start-up check shown on the regulator page. (The rows are
changed past the append-only triggers, as an attacker with the database file could.)"""

from __future__ import annotations

import io

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import text

from app.cli import main
from app.main import create_app
from tests.web.conftest import bearer, connect


def _verify(monkeypatch, capsys, settings) -> tuple[int, str]:
    monkeypatch.setattr("sys.stdin", io.StringIO(""))
    code = main(["audit", "verify", "--data-dir", str(settings.data_dir)])
    out = capsys.readouterr()
    return code, out.out + out.err


def _tamper(settings, sql: str, **params) -> None:
    with connect(settings) as conn:
        if conn.dialect.name == "sqlite":
            conn.execute(text("DROP TRIGGER audit_events_no_update"))
            conn.execute(text("DROP TRIGGER audit_events_no_delete"))
        else:
            conn.execute(text("ALTER TABLE audit_events DISABLE TRIGGER USER"))
        conn.execute(text(sql), params)
        conn.commit()


@pytest.fixture
def used(settings, monkeypatch):
    monkeypatch.setenv("GROUNDRISK_DATABASE_URL", settings.database_url)
    with TestClient(create_app(settings)) as c:
        for name in ("a", "b", "c"):
            c.post("/api/flights", json={"name": name}, headers=bearer("analyst"))
        c.get("/api/flights")  # a denied (401) attempt: audited too
    return settings


def test_intact_after_use(used, monkeypatch, capsys):
    code, out = _verify(monkeypatch, capsys, used)
    assert code == 0 and "audit trail intact" in out and "chained events verified" in out
    with TestClient(create_app(used)) as c:
        page = c.get("/regulator", headers={**bearer("regulator"), "accept": "text/html"}).text
        assert "hash chain of the newest" in page and "intact" in page


@pytest.mark.parametrize("change, reason", [
    ("UPDATE audit_events SET after = 'forged' WHERE action = 'flight.create' AND object_id = '2'", "was changed"),
    ("DELETE FROM audit_events WHERE action = 'flight.create' AND object_id = '2'", "missing, reordered"),
    ("DELETE FROM audit_events WHERE id = (SELECT max(id) FROM audit_events)", "newest events were removed"),
])
def test_tampering_is_found(used, monkeypatch, capsys, change, reason):
    _tamper(used, change)
    code, out = _verify(monkeypatch, capsys, used)
    assert code == 1 and "audit trail broken at event" in out and reason in out
    with TestClient(create_app(used)) as c:
        page = c.get("/regulator", headers={**bearer("regulator"), "accept": "text/html"}).text
        assert "Audit trail BROKEN" in page and reason in page
