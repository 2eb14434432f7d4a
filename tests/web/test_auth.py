"""Accounts and the policy: every route x role (401 anonymous, 403 wrong role), login cookies, CSRF,
API tokens, the append-only audit trail, inference rate limits and security headers."""

from __future__ import annotations

import re

import pytest
from fastapi.routing import iter_route_contexts
from fastapi.testclient import TestClient
from sqlalchemy import text
from sqlalchemy.exc import IntegrityError

from app import policy
from app.main import create_app
from tests.web.conftest import PASSWORDS, ROLES, bearer, connect, encode, login, synthetic_rgb

SAMPLE_PARAMS = {"layer": "risk", "kind": "classes", "token_id": "999999", "user_id": "999999"}  # ids that do not
# exist: the matrix must not revoke the tokens or disable the users it calls with


def api_routes(app) -> list[tuple[str, str]]:
    """Every (method, path template) the app serves, plain routes and mounts included."""
    out = []
    for route in iter_route_contexts(app.router.routes):
        methods = getattr(route, "methods", None) or {"GET"}
        out += [(m, route.path) for m in sorted(methods) if m != "HEAD"]
    return sorted(set(out))


def url_for(template: str) -> str:
    return re.sub(r"\{(\w+)(:\w+)?\}", lambda m: SAMPLE_PARAMS.get(m.group(1), "1"), template)


def test_every_route_has_a_policy_entry(app_client):
    missing = [r for r in api_routes(app_client.app) if r not in policy.POLICY and r not in policy.PUBLIC]
    assert not missing, f"add these to app.policy.POLICY: {missing}"
    assert all(set(roles) <= set(policy.ROLES) for roles in policy.POLICY.values())


def test_route_role_matrix(app_client, capsys):
    """Anonymous -> 401 on every protected route; each role -> 403 exactly where the policy says so."""
    checked = 0
    for method, template in api_routes(app_client.app):
        if (method, template) in policy.PUBLIC or template.startswith("/static"):
            continue
        url = url_for(template)
        anon = app_client.request(method, url, headers={"accept": "application/json"})
        assert anon.status_code == 401, (method, template, anon.status_code)
        for role in ROLES:
            r = app_client.request(method, url, headers={**bearer(role), "accept": "application/json"})
            allowed = role in policy.POLICY[(method, template)]
            if allowed:
                assert r.status_code not in (401, 403), (method, template, role, r.status_code, r.text)
            else:
                assert r.status_code == 403 and role in r.json()["detail"], (method, template, role, r.text)
            checked += 1
    with capsys.disabled():
        print(f"\nroute x role matrix: {checked} (route, role) pairs checked")
    assert checked >= 4 * 20


def test_unknown_route_is_denied_with_the_missing_entry(app_client):
    @app_client.app.get("/api/unlisted")
    def unlisted() -> dict:
        return {"ok": True}

    r = app_client.get("/api/unlisted", headers=bearer("admin"))
    assert r.status_code == 403 and "('GET', '/api/unlisted')" in r.json()["detail"]


def test_login_cookie_flags_redirects_and_logout(settings):
    with TestClient(create_app(settings), base_url="https://testserver") as c:
        page = c.get("/", headers={"accept": "text/html"}, follow_redirects=False)
        assert page.status_code == 303 and page.headers["location"] == "/login?next=/"
        bad = c.post("/login", data={"username": "analyst", "password": "wrong"}, follow_redirects=False)
        assert bad.status_code == 401 and "Wrong username or password" in bad.text
        r = c.post("/login", data={"username": "analyst", "password": PASSWORDS["analyst"],
                                   "next": "//evil.example/x"}, follow_redirects=False)
        assert r.status_code == 303 and r.headers["location"] == "/"
        cookie = r.headers["set-cookie"].lower()
        assert "httponly" in cookie and "samesite=lax" in cookie and "secure" in cookie
        assert c.get("/api/me").json()["username"] == "analyst"
        html = c.get("/", headers={"accept": "text/html"}).text
        token = re.search(r'name="csrf-token" content="([^"]+)"', html).group(1)
        assert c.post("/logout", data={"csrf_token": "nope"}).status_code == 403
        out = c.post("/logout", data={"csrf_token": token}, follow_redirects=False)
        assert out.status_code == 303 and out.headers["location"] == "/login"
        assert c.get("/api/me").status_code == 401


def test_csrf_on_cookie_sessions_and_bearer_exempt(app_client):
    login(app_client, "analyst")
    token = app_client.headers.pop("X-CSRF-Token")
    r = app_client.post("/api/flights", json={"name": "x"})
    assert r.status_code == 403 and "CSRF" in r.json()["detail"]
    assert app_client.post("/api/flights", json={"name": "x"}, headers={"X-CSRF-Token": "bad"}).status_code == 403
    assert app_client.post("/api/flights", json={"name": "x"}, headers={"X-CSRF-Token": token}).status_code == 201
    app_client.cookies.clear()
    assert app_client.post("/api/flights", json={"name": "y"}, headers=bearer("analyst")).status_code == 201


def test_tokens_users_and_disabled_login(app_client):
    created = app_client.post("/api/tokens", json={"name": "script"}, headers=bearer("admin"))
    assert created.status_code == 201
    secret = created.json()["token"]
    assert app_client.get("/api/me", headers={"Authorization": f"Bearer {secret}"}).json()["role"] == "admin"
    assert app_client.get("/api/me", headers={"Authorization": "Bearer grk_wrong"}).status_code == 401
    with connect(app_client.app.state.groundrisk.settings) as conn:
        assert secret not in str(conn.execute(text("SELECT * FROM api_tokens")).all())
    r = app_client.post("/api/users", json={"username": "bob", "role": "annotator", "password": "long-enough"},
                        headers=bearer("admin"))
    assert r.status_code == 201 and r.json()["role"] == "annotator"
    dup = app_client.post("/api/users", json={"username": "bob", "role": "annotator", "password": "long-enough"},
                          headers=bearer("admin"))
    assert dup.status_code == 409
    assert [u["username"] for u in app_client.get("/api/users", headers=bearer("admin")).json()][-1] == "bob"


def test_audit_trail_records_changes_and_is_append_only(client):
    flight = client.post("/api/flights", json={"name": "audited"}).json()["id"]
    client.post(f"/api/flights/{flight}/media", files=[("files", ("a.jpg", encode(synthetic_rgb()), "image/jpeg"))])
    (table,) = client.get("/api/risk-tables").json()
    entries = [{"class_id": e["class_id"], "level": e["level"]} for e in table["entries"]]
    entries[0]["level"] = (entries[0]["level"] + 1) % 6  # a version records a change
    v2 = client.post("/api/risk-tables", json={"name": table["name"], "entries": entries}).json()
    client.post(f"/api/risk-tables/{v2['id']}/default")
    assert client.get("/api/audit").status_code == 403  # analysts do not read the audit trail
    events = client.get("/api/audit", headers=bearer("regulator")).json()
    actions = [(e["actor"], e["action"], e["before"], e["after"]) for e in events]
    assert ("analyst", "risk_table.set_default", str(table["id"]), str(v2["id"])) in actions
    assert ("analyst", "risk_table.create", str(table["id"]), str(v2["id"])) in actions
    assert {"flight.create", "media.upload", "session.login"} <= {e["action"] for e in events}
    assert client.delete("/api/audit", headers=bearer("admin")).status_code == 405
    page = client.get("/audit", headers={**bearer("admin"), "accept": "text/html"})
    assert page.status_code == 200 and "risk_table.set_default" in page.text
    for sql in ("UPDATE audit_events SET actor = 'x'", "DELETE FROM audit_events"):
        with connect(client.app.state.groundrisk.settings) as conn, pytest.raises(IntegrityError, match="append-only"):
            conn.execute(text(sql))


def test_inference_rate_limit_is_per_user(settings):
    from dataclasses import replace

    with TestClient(create_app(replace(settings, inference_burst=2, inference_rate_per_minute=1))) as c:
        statuses = [c.post("/api/jobs/999/retry", headers=bearer("analyst")).status_code for _ in range(3)]
        assert statuses == [404, 404, 429]
        r = c.post("/api/jobs/999/retry", headers=bearer("analyst"))
        assert "too many inference requests" in r.json()["detail"] and int(r.headers["retry-after"]) > 0
        assert c.post("/api/jobs/999/retry", headers=bearer("admin")).status_code == 404  # own bucket


def test_security_headers_and_escaping(client):
    for path in ("/", "/api/flights", "/healthz", "/login", "/static/js/api.js"):
        h = client.get(path).headers
        assert h["x-content-type-options"] == "nosniff", path
        csp = h["content-security-policy"]
        assert "frame-ancestors 'none'" in csp and "script-src 'self'" in csp and "unsafe-inline'; img" in csp
        assert "script-src 'self';" in csp and "referrer-policy" in h
    docs = client.get("/docs")
    assert "script-src 'self' 'sha256-" in docs.headers["content-security-policy"]
    assert "http" not in docs.headers["content-security-policy"]
    assert not re.findall(r'(?:src|href)="https?://', docs.text), "the docs page loads nothing from the internet"
    for asset in re.findall(r'(?:src|href)="(/docs/assets/[^"]+)"', docs.text):
        assert client.get(asset).status_code == 200, asset
    assert len(re.findall(r'(?:src|href)="/docs/assets/', docs.text)) >= 2
    flight = client.post("/api/flights", json={"name": "<script>alert(1)</script>", "notes": "<img src=x>"}).json()
    page = client.get(f"/flights/{flight['id']}").text + client.get("/").text
    assert "<script>alert(1)</script>" not in page and "&lt;script&gt;alert(1)&lt;/script&gt;" in page


def test_request_size_limit(settings):
    from dataclasses import replace

    with TestClient(create_app(replace(settings, max_request_bytes=1000))) as c:
        r = c.post("/api/flights/1/media", headers=bearer("analyst"),
                   files=[("files", ("a.jpg", b"x" * 5000, "image/jpeg"))])
        assert r.status_code == 413 and "larger than" in r.json()["detail"]
