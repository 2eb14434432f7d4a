"""Login throttling (app/services/logins.py) through POST /login: locked after N failures per (username,
address) with 429 + Retry-After even for the right password, unlocked once the window passes, reset by a
success, other usernames and addresses unaffected, every failed and throttled attempt in the audit trail
(aggregated, actor 'anonymous'),
and the counts shared by two app instances on one database."""

from __future__ import annotations

from dataclasses import replace
from datetime import timedelta

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import text

from app.main import create_app
from app.models import utcnow
from tests.web.conftest import PASSWORDS, bearer, connect

MAX = 3


@pytest.fixture
def throttled(settings):
    """Settings with a low failure limit."""
    return replace(settings, login_max_failures=MAX, login_window_s=600)


@pytest.fixture
def clock(monkeypatch):
    """The throttle's clock, moved on with ``clock.advance(seconds)``."""

    class Clock:
        offset = timedelta()

        def advance(self, seconds: float) -> None:
            self.offset += timedelta(seconds=seconds)

    c = Clock()
    monkeypatch.setattr("app.services.logins.utcnow", lambda: utcnow() + c.offset)
    return c


def attempt(client: TestClient, username: str, password: str):
    return client.post("/login", data={"username": username, "password": password}, follow_redirects=False)


def fail(client: TestClient, username: str = "analyst", times: int = MAX) -> None:
    assert [attempt(client, username, "wrong-password").status_code for _ in range(times)] == [401] * times


def test_locked_after_n_failures_even_with_the_right_password(throttled, clock):
    with TestClient(create_app(throttled)) as c:
        fail(c, "Analyst", MAX - 1)
        fail(c, "ANALYST", 1)  # the username counts case-insensitively
        r = attempt(c, "analyst", PASSWORDS["analyst"])
        assert r.status_code == 429 and "set-cookie" not in r.headers
        assert "Too many failed logins" in r.text and 'id="login-error"' in r.text  # the login page again
        assert 0 < int(r.headers["retry-after"]) <= 600
        clock.advance(590)
        assert 1 <= int(attempt(c, "analyst", PASSWORDS["analyst"]).headers["retry-after"]) <= 10
        clock.advance(11)  # the window has passed: unlocked
        assert attempt(c, "analyst", PASSWORDS["analyst"]).status_code == 303


def test_other_usernames_and_addresses_are_unaffected(throttled):
    app = create_app(throttled)
    with TestClient(app) as c, TestClient(app, client=("10.0.0.7", 50000)) as elsewhere:
        fail(c, "analyst")
        assert attempt(c, "analyst", PASSWORDS["analyst"]).status_code == 429
        assert attempt(c, "admin", PASSWORDS["admin"]).status_code == 303
        assert attempt(elsewhere, "analyst", PASSWORDS["analyst"]).status_code == 303


def test_success_resets_the_count(throttled):
    with TestClient(create_app(throttled)) as c:
        fail(c, "analyst", MAX - 1)
        assert attempt(c, "analyst", PASSWORDS["analyst"]).status_code == 303
        fail(c, "analyst", MAX - 1)  # would be 429 on the last one without the reset
        assert attempt(c, "analyst", PASSWORDS["analyst"]).status_code == 303


def test_failures_are_shared_across_app_instances_and_audited(throttled):
    with TestClient(create_app(throttled)) as one, TestClient(create_app(throttled)) as two:
        fail(one, "analyst", MAX - 1)
        fail(two, "analyst", 1)
        assert attempt(one, "analyst", PASSWORDS["analyst"]).status_code == 429
    with TestClient(create_app(throttled)) as three:  # the first two wrote their summaries when they stopped
        events = three.get("/api/audit?actor=anonymous", headers=bearer("regulator")).json()
    failed = [e for e in events if e["action"] == "session.login_failed"]
    assert all(e["object_id"] == "testclient" and e["after"] is None for e in failed)
    assert {e["detail"].get("claimed") for e in failed if not e["detail"].get("aggregated")} == {"analyst"}
    attempts = sum(e["detail"]["count"] if e["detail"].get("aggregated") else 1 for e in failed)
    assert attempts == MAX and len(failed) == 3  # one row per instance, one summary of the repeat
    summary = next(e for e in failed if e["detail"].get("aggregated"))
    assert summary["detail"]["subjects"] == ["analyst"] and summary["detail"]["statuses"] == {"401": 1}
    assert any(e["action"] == "session.login_throttled" and e["detail"]["claimed"] == "analyst" for e in events)
    with connect(throttled) as conn:
        dump = str(conn.execute(text("SELECT * FROM audit_events")).all())
        dump += str(conn.execute(text("SELECT * FROM login_failures")).all())
    assert "wrong-password" not in dump and PASSWORDS["analyst"] not in dump
