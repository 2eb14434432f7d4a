"""Smaller hardening findings, each reproduced: login CSRF (a cross-site login form), another user's draft
submitted, an old label version reviewed after newer ones, the audit trail in an analyst's report, and
concurrent saves of one risk table (201 or 409, never 500)."""

from __future__ import annotations

import threading

import httpx
import numpy as np
import pytest

from app.risk.render import encode_png
from tests.web.conftest import PASSWORDS, bearer, encode, synthetic_rgb, wait_job


@pytest.mark.parametrize("headers", [{"Origin": "https://evil.example"}, {"Sec-Fetch-Site": "cross-site"},
                                     {"Origin": "null"}])
def test_a_cross_site_login_form_gets_no_session(app_client, headers):
    r = app_client.post("/login", data={"username": "analyst", "password": PASSWORDS["analyst"]},
                        headers=headers, follow_redirects=False)
    assert r.status_code == 403 and "another site" in r.text and "set-cookie" not in r.headers


@pytest.mark.parametrize("headers", [{"Origin": "http://testserver"}, {"Sec-Fetch-Site": "same-origin"}, {}])
def test_a_same_site_or_script_login_works(app_client, headers):
    r = app_client.post("/login", data={"username": "analyst", "password": PASSWORDS["analyst"]},
                        headers=headers, follow_redirects=False)
    assert r.status_code == 303 and "groundrisk_session" in r.headers["set-cookie"]


def _media_with_prediction(c) -> tuple[int, int, np.ndarray]:
    flight = c.post("/api/flights", json={"name": "low"}, headers=bearer("analyst")).json()["id"]
    (item,) = c.post(f"/api/flights/{flight}/media", headers=bearer("analyst"),
                     files=[("files", ("a.png", encode(synthetic_rgb(120, 80), "PNG"), "image/png"))]).json()
    wait_job(lambda p: c.get(p, headers=bearer("analyst")), item["prediction"]["job"]["id"])
    return item["id"], item["prediction"]["id"], np.full((80, 120), 3, np.uint8)


def _save(c, media_id, ids, parent, role):
    r = c.post(f"/api/media/{media_id}/labels", data={"parent": parent}, headers=bearer(role),
               files={"mask": ("m.png", encode_png(ids), "image/png")})
    assert r.status_code == 201, r.text
    return r.json()


def test_drafts_are_submitted_by_their_author_and_only_the_newest_version_is_reviewed(app_client):
    c = app_client
    media_id, pred_id, ids = _media_with_prediction(c)
    v1 = _save(c, media_id, ids, f"prediction:{pred_id}", "annotator")
    r = c.post(f"/api/labels/{v1['id']}/submit", headers=bearer("analyst"))
    assert r.status_code == 409 and "only its author" in r.json()["detail"]
    assert c.post(f"/api/labels/{v1['id']}/submit", headers=bearer("annotator")).status_code == 200
    ids[0:10] = 15
    v2 = _save(c, media_id, ids, f"label:{v1['id']}", "annotator")
    r = c.post(f"/api/labels/{v1['id']}/review", json={"decision": "accept"}, headers=bearer("analyst"))
    assert r.status_code == 409 and r.json()["latest"] == v2["id"] and "newest version" in r.json()["detail"]
    assert c.post(f"/api/labels/{v2['id']}/submit", headers=bearer("admin")).status_code == 200  # admins may
    r = c.post(f"/api/labels/{v2['id']}/review", json={"decision": "accept"}, headers=bearer("analyst"))
    assert r.status_code == 200 and r.json()["status"] == "accepted"


def test_the_report_shows_the_audit_trail_only_to_auditors(app_client):
    media_id, _, _ = _media_with_prediction(app_client)
    flight = app_client.get(f"/api/media/{media_id}", headers=bearer("analyst")).json()["flight_id"]
    as_analyst = app_client.get(f"/api/flights/{flight}/report.json", headers=bearer("analyst")).json()
    as_regulator = app_client.get(f"/api/flights/{flight}/report.json", headers=bearer("regulator")).json()
    assert as_analyst["audit"] is None and as_regulator["audit"]
    html = app_client.get(f"/api/flights/{flight}/report.html", headers=bearer("analyst")).text
    assert "shown to the admin and regulator roles only" in html and "media.upload" not in html


def test_concurrent_versions_of_one_table_are_201_or_409(live_server):
    with httpx.Client(base_url=live_server.url, headers=bearer("analyst"), timeout=60) as c:
        default = c.get("/api/risk-tables").json()[0]
    levels = [e["level"] for e in default["entries"]]
    statuses: list[int] = []

    def save(i: int) -> None:
        entries = [{"class_id": k, "level": (lv + 1 + (i + k) % 4) % 6 if k == i % 24 else lv}
                   for k, lv in enumerate(levels)]
        with httpx.Client(base_url=live_server.url, headers=bearer("analyst"), timeout=60) as c:
            statuses.append(c.post("/api/risk-tables", json={"name": "race", "entries": entries}).status_code)

    threads = [threading.Thread(target=save, args=(i,)) for i in range(40)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert set(statuses) <= {201, 409}, statuses
    with httpx.Client(base_url=live_server.url, headers=bearer("analyst"), timeout=60) as c:
        versions = sorted(t["version"] for t in c.get("/api/risk-tables").json() if t["name"] == "race")
    assert versions == list(range(1, statuses.count(201) + 1)) and statuses.count(201) >= 20
