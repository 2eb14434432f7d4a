"""Refused attempts in the audit trail (app/services/denials.py): a 403 names the authenticated caller and the
route, an anonymous flood of 401s or failed logins costs two rows (the first, then one summary with the
count), windows close into summaries, and a failed login's actor is 'anonymous' with the claimed name in
the detail."""

from __future__ import annotations

import time

from fastapi.testclient import TestClient

from app.db import make_engine, make_session_factory
from app.main import create_app
from app.services.denials import DenialLog
from tests.web.conftest import bearer


def _events(settings, **query) -> list[dict]:
    with TestClient(create_app(settings)) as c:
        return c.get("/api/audit", params={"limit": 1000, **query}, headers=bearer("admin")).json()


def test_a_forbidden_call_is_audited_with_the_caller_and_the_route(app_client, settings):
    r = app_client.post("/api/models/1/activate", headers=bearer("annotator"))
    assert r.status_code == 403
    event = next(e for e in _events(settings, actor="annotator") if e["action"] == "request.denied")
    assert event["object_type"] == "client" and event["object_id"] == "testclient"
    assert event["detail"]["subject"] == "POST /api/models/{version_id}/activate"
    assert event["detail"]["status"] == 403 and event["detail"]["reason"] == "role annotator"


def test_an_anonymous_flood_costs_two_rows(settings):
    with TestClient(create_app(settings)) as c:
        for _ in range(150):
            assert c.get("/api/flights").status_code == 401
        for i in range(40):
            assert c.post("/login", data={"username": f"guess{i}", "password": "x" * 8}).status_code in (401, 429)
    denied = [e for e in _events(settings, actor="anonymous")]
    requests = [e for e in denied if e["action"] == "request.denied"]
    logins = [e for e in denied if e["action"] == "session.login_failed"]
    assert len(requests) == 2 and len(logins) == 2, [(e["action"], e["detail"]) for e in denied]
    summary = next(e for e in requests if e["detail"].get("aggregated"))
    assert summary["detail"]["count"] == 149 and summary["detail"]["subjects"] == ["GET /api/flights"]
    first_login = next(e for e in logins if not e["detail"].get("aggregated"))
    assert first_login["detail"]["claimed"] == "guess0" and first_login["actor"] == "anonymous"
    login_summary = next(e for e in logins if e["detail"].get("aggregated"))
    assert login_summary["detail"]["count"] == 39 and login_summary["detail"]["distinct_subjects"] == 39
    assert len(login_summary["detail"]["subjects"]) == 10


def test_a_closed_window_is_summarised_at_the_next_attempt(settings):
    engine = make_engine(settings.database_url)
    try:
        log = DenialLog(make_session_factory(engine), window_s=0.3)
        for _ in range(3):
            log.note(action="request.denied", address="10.0.0.1", actor=None, subject="GET /x", status=401)
        log.note(action="request.denied", address="10.0.0.2", actor="bob", subject="GET /y", status=403)
        time.sleep(0.35)
        log.note(action="request.denied", address="10.0.0.1", actor=None, subject="GET /x", status=401)
    finally:
        engine.dispose()
    rows = [(e["object_id"], e["actor"], e["detail"].get("aggregated", False), e["detail"].get("count"))
            for e in reversed(_events(settings, object_type="client"))]
    assert rows == [("10.0.0.1", "anonymous", False, None), ("10.0.0.2", "bob", False, None),
                    ("10.0.0.1", "anonymous", True, 2), ("10.0.0.1", "anonymous", False, None)]
