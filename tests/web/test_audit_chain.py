"""The audit trail as a hash chain: intact after real use; a changed byte, a removed row and a cut-off tail are
each found by `groundrisk audit verify` and by the start-up check shown on the regulator page. (The rows are
changed past the append-only triggers, as an attacker with the database file could.)"""

from __future__ import annotations

import io

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import func, text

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
            conn.execute(text("DROP TRIGGER IF EXISTS audit_events_no_update"))
            conn.execute(text("DROP TRIGGER IF EXISTS audit_events_no_delete"))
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


def _rehash_plainly(settings) -> None:
    """Re-hash the whole trail with plain sha256 and move the head to match (what an attacker without the key can
    do after editing a row; also what an installation's unkeyed trail from before issue 35 looks like)."""
    from sqlalchemy import select, update

    from app import models
    from app.db import make_engine
    from app.services.audit import event_hash

    engine = make_engine(settings.database_url)
    try:
        with engine.begin() as conn:
            prev = None
            for row in conn.execute(select(models.AuditEvent).order_by(models.AuditEvent.id)).all():
                event = models.AuditEvent(**{c: getattr(row, c) for c in row._fields})
                event.prev_sha256 = prev
                prev = event_hash(event)
                conn.execute(update(models.AuditEvent).where(models.AuditEvent.id == row.id)
                             .values(prev_sha256=event.prev_sha256, sha256=prev))
            conn.execute(update(models.AuditChain).values(head_sha256=prev,
                                                          head_id=select(func.max(models.AuditEvent.id))
                                                          .scalar_subquery()))
    finally:
        engine.dispose()


def test_the_chain_is_keyed_outside_the_database(used, monkeypatch, capsys):
    from app.services.audit import KEY_FILE

    key = used.data_dir / "signing" / KEY_FILE
    assert key.stat().st_mode & 0o777 == 0o600
    with connect(used) as conn:
        dump = str(conn.execute(text("SELECT * FROM audit_events")).all())
        dump += str(conn.execute(text("SELECT * FROM audit_chain")).all())
    secret = __import__("json").loads(key.read_text())["secret"]
    assert secret not in dump
    _tamper(used, "UPDATE audit_events SET after = 'forged' WHERE action = 'flight.create' AND object_id = '2'")
    _rehash_plainly(used)  # every link and the head consistent again, but not keyed
    code, out = _verify(monkeypatch, capsys, used)
    assert code == 1 and "re-hashed without the chain's key" in out


def test_an_all_legacy_trail_is_refused_once_the_chain_was_keyed(used, monkeypatch, capsys):
    _tamper(used, "UPDATE audit_events SET sha256 = NULL, prev_sha256 = NULL")
    with connect(used) as conn:
        conn.execute(text("UPDATE audit_chain SET head_sha256 = NULL, head_id = NULL"))
        conn.commit()
    code, out = _verify(monkeypatch, capsys, used)
    assert code == 1 and "without its keyed hash" in out


def test_an_unkeyed_trail_is_kept_and_keyed_from_the_upgrade_on(used, monkeypatch, capsys):
    from app.services.audit import KEY_FILE

    _tamper(used, "SELECT 1")  # the triggers off, as before an upgrade's re-hash
    _rehash_plainly(used)
    (used.data_dir / "signing" / KEY_FILE).unlink()  # an installation from before the key
    with TestClient(create_app(used)) as c:  # the start makes the key: keyed from the next event on
        c.post("/api/flights", json={"name": "after the upgrade"}, headers=bearer("analyst"))
    code, out = _verify(monkeypatch, capsys, used)
    assert code == 0 and "audit trail intact" in out
    _tamper(used, "UPDATE audit_events SET after = 'x' WHERE id = (SELECT min(id) FROM audit_events)")
    code, out = _verify(monkeypatch, capsys, used)
    assert code == 1  # the unkeyed part stays pinned by the key file's anchor


def test_a_signed_report_carries_the_head_and_finds_a_cut_tail(used, monkeypatch, capsys):
    with TestClient(create_app(used)) as c:
        flight = c.get("/api/flights", headers=bearer("analyst")).json()[0]["id"]
        report = c.get(f"/api/flights/{flight}/report.json", headers=bearer("regulator")).json()
        head = report["audit_chain"]
        assert isinstance(head["head_id"], int) and len(head["head_sha256"]) == 64
        assert c.post("/api/reports/verify", json=report, headers=bearer("regulator")).json()["valid"]
    _tamper(used, "DELETE FROM audit_events WHERE id >= :cut", cut=head["head_id"])
    with connect(used) as conn:  # the head row moved to the new last event: the chain itself looks whole
        conn.execute(text("UPDATE audit_chain SET head_id = (SELECT max(id) FROM audit_events), head_sha256 = "
                          "(SELECT sha256 FROM audit_events ORDER BY id DESC LIMIT 1)"))
        conn.commit()
    with TestClient(create_app(used)) as c:
        verdict = c.post("/api/reports/verify", json=report, headers=bearer("regulator")).json()
    assert not verdict["valid"] and any("audit trail was cut or rewritten" in m for m in verdict["hash_mismatches"])
