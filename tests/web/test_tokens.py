"""API tokens that can be listed, revoked and expire, tokens made from a browser session that end at its
logout, and user disable (API and CLI) that ends every session and token of the account at once."""

from __future__ import annotations

import io
from datetime import datetime, timedelta

from fastapi.testclient import TestClient

from app.cli import main
from app.main import create_app
from app.models import utcnow
from tests.web.conftest import PASSWORDS, TOKENS, bearer, login


def _me(client, token: str) -> int:
    return client.get("/api/me", headers={"Authorization": f"Bearer {token}"}).status_code


def test_tokens_listed_revoked_and_only_by_their_owner_or_an_admin(app_client):
    c = app_client
    made = c.post("/api/tokens", json={"name": "script", "expires_days": 7}, headers=bearer("admin"))
    assert made.status_code == 201, made.text
    token, expires = made.json()["token"], made.json()["expires_at"]
    assert _me(c, token) == 200
    assert timedelta(days=6.99) < datetime.fromisoformat(expires) - utcnow() < timedelta(days=7.01)
    mine = c.get("/api/tokens", headers=bearer("admin")).json()
    assert [t["name"] for t in mine][:2] == ["script", "tests"] and all(t["username"] == "admin" for t in mine)
    assert "token" not in mine[0] and mine[0]["active"] and not mine[0]["from_session"]
    assert c.get("/api/tokens?everyone=true", headers=bearer("annotator")).status_code == 403
    everyone = c.get("/api/tokens?everyone=true", headers=bearer("admin")).json()
    assert {t["username"] for t in everyone} >= {"admin", "analyst", "annotator", "regulator"}

    tid = mine[0]["id"]
    assert c.delete(f"/api/tokens/{tid}", headers=bearer("analyst")).status_code == 404  # not the owner
    assert _me(c, token) == 200
    r = c.delete(f"/api/tokens/{tid}", headers=bearer("admin"))
    assert r.status_code == 200 and r.json()["revoked_at"] and not r.json()["active"]
    assert _me(c, token) == 401
    browser = TestClient(c.app)  # a regulator's browser session on the running app (no second start-up)
    try:
        other = login(browser, "regulator").post("/api/tokens", json={"name": "b"}).json()["token"]
    finally:
        browser.close()
    oid = c.get("/api/tokens", headers=bearer("regulator")).json()[0]["id"]
    assert c.delete(f"/api/tokens/{oid}", headers=bearer("analyst")).status_code == 404  # not the owner
    assert c.delete(f"/api/tokens/{oid}", headers=bearer("admin")).status_code == 200 and _me(c, other) == 401
    actions = [e["action"] for e in c.get("/api/audit?object_type=api_token", headers=bearer("admin")).json()]
    assert actions.count("token.revoke") == 2
    assert c.post("/api/tokens", json={"expires_days": 400}, headers=bearer("admin")).status_code == 422


def test_a_token_cannot_mint_tokens_and_an_admins_child_never_outlives_it(app_client):
    c = app_client
    for role in ("analyst", "annotator", "regulator"):
        r = c.post("/api/tokens", json={"name": "minted", "expires_days": 365}, headers=bearer(role))
        assert r.status_code == 403 and "a token cannot make tokens" in r.json()["detail"], r.text
    parent = c.post("/api/tokens", json={"name": "parent", "expires_days": 2}, headers=bearer("admin")).json()
    auth = {"Authorization": f"Bearer {parent['token']}"}
    child = c.post("/api/tokens", json={"name": "child", "expires_days": 365}, headers=auth).json()
    grandchild = c.post("/api/tokens", json={"name": "grandchild"},
                        headers={"Authorization": f"Bearer {child['token']}"}).json()
    assert child["expires_at"] == parent["expires_at"] == grandchild["expires_at"]  # not 365 days
    assert _me(c, child["token"]) == 200 and _me(c, grandchild["token"]) == 200
    pid = next(t["id"] for t in c.get("/api/tokens", headers=bearer("admin")).json() if t["name"] == "parent")
    assert c.delete(f"/api/tokens/{pid}", headers=bearer("admin")).status_code == 200
    assert _me(c, parent["token"]) == _me(c, child["token"]) == _me(c, grandchild["token"]) == 401
    revoke = [e for e in c.get("/api/audit?object_type=api_token", headers=bearer("admin")).json()
              if e["action"] == "token.revoke"]
    assert revoke[0]["detail"] == {"children_revoked": 2}


def test_tokens_expire(app_client, monkeypatch):
    token = app_client.post("/api/tokens", json={"expires_days": 1}, headers=bearer("admin")).json()["token"]
    assert _me(app_client, token) == 200
    later = utcnow() + timedelta(days=1, minutes=1)
    monkeypatch.setattr("app.services.accounts.utcnow", lambda: later)
    assert _me(app_client, token) == 401
    listed = app_client.get("/api/tokens", headers=bearer("admin")).json()
    assert listed and all(t["active"] is False for t in listed if t["name"] == "")


def test_a_token_made_in_a_browser_session_ends_with_its_logout(settings):
    with TestClient(create_app(settings)) as c:
        login(c, "analyst")
        r = c.post("/api/tokens", json={"name": "from the browser"})
        assert r.status_code == 201, r.text
        token = r.json()["token"]
        listed = c.get("/api/tokens").json()[0]
        assert listed["from_session"] and _me(c, token) == 200
        session_end = utcnow() + timedelta(hours=settings.session_hours)
        assert r.json()["expires_at"] <= session_end.isoformat()
        c.post("/logout", headers={"X-CSRF-Token": c.headers["X-CSRF-Token"]})
        assert _me(c, token) == 401
        assert _me(c, TOKENS["analyst"]) == 200  # a token made outside the session is untouched


def test_disable_ends_sessions_and_tokens_and_enable_restores_login(settings):
    with TestClient(create_app(settings)) as c, TestClient(create_app(settings)) as browser:
        login(browser, "annotator")
        assert browser.get("/api/me").status_code == 200
        uid = browser.get("/api/me").json()["id"]
        assert c.post(f"/api/users/{uid}/disable", headers=bearer("analyst")).status_code == 403
        r = c.post(f"/api/users/{uid}/disable", headers=bearer("admin"))
        assert r.status_code == 200 and r.json()["disabled"]
        assert browser.get("/api/me").status_code == 401
        assert _me(c, TOKENS["annotator"]) == 401
        r = c.post("/login", data={"username": "annotator", "password": PASSWORDS["annotator"]},
                   follow_redirects=False)
        assert r.status_code == 401
        event = c.get("/api/audit?object_type=user", headers=bearer("admin")).json()[0]
        assert event["action"] == "user.disable" and event["detail"] == {"sessions_ended": 1, "tokens_revoked": 1}
        admin_id = c.get("/api/me", headers=bearer("admin")).json()["id"]
        r = c.post(f"/api/users/{admin_id}/disable", headers=bearer("admin"))
        assert r.status_code == 409 and "last enabled admin" in r.json()["detail"]
        assert c.post(f"/api/users/{uid}/enable", headers=bearer("admin")).json()["disabled"] is False
        login(browser, "annotator")
        assert browser.get("/api/me").status_code == 200
        assert _me(c, TOKENS["annotator"]) == 401  # revoked tokens stay revoked


def _cli(monkeypatch, capsys, argv):
    monkeypatch.setattr("sys.stdin", io.StringIO(""))
    code = main(argv)
    out = capsys.readouterr()
    return code, out.out, out.err


def test_cli_lists_revokes_disables(settings, monkeypatch, capsys):
    monkeypatch.setenv("GROUNDRISK_DATA_DIR", str(settings.data_dir))
    monkeypatch.setenv("GROUNDRISK_DATABASE_URL", settings.database_url)
    code, token, _ = _cli(monkeypatch, capsys, ["token", "create", "regulator", "--days", "3", "--label", "ci"])
    token = token.strip()
    code, out, _ = _cli(monkeypatch, capsys, ["token", "list", "regulator"])
    assert code == 0 and "\tregulator\tci\tactive\texpires " in out
    tid = out.splitlines()[0].split("\t")[0]
    with TestClient(create_app(settings)) as c:
        assert _me(c, token) == 200
        code, out, _ = _cli(monkeypatch, capsys, ["token", "revoke", tid])
        assert code == 0 and f"revoked token {tid} of regulator" in out
        assert _me(c, token) == 401
        code, out, _ = _cli(monkeypatch, capsys, ["user", "disable", "analyst"])
        assert code == 0 and "its tokens revoked" in out and _me(c, TOKENS["analyst"]) == 401
        code, out, _ = _cli(monkeypatch, capsys, ["user", "list"])
        assert "analyst\tanalyst\tdisabled" in out
        code, _, err = _cli(monkeypatch, capsys, ["user", "disable", "nobody"])
        assert code == 2 and "no user 'nobody'" in err
        code, _, err = _cli(monkeypatch, capsys, ["token", "revoke", "999999"])
        assert code == 2 and "no token 999999" in err
