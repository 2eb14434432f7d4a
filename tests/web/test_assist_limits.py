"""Issue 35 (5): GrabCut calls are bounded: one per user at a time (429 at once) and a few in all (the next waits,
then 503 with Retry-After), through a real server; a free slot serves as before."""

from __future__ import annotations

from contextlib import ExitStack

import httpx

from app.services import assist
from tests.web.conftest import bearer
from tests.web.test_assist_api import BOX, disc_media  # noqa: F401 (the fixture)


def test_grabcut_is_one_per_user_and_a_few_in_all(http, live_server, disc_media, monkeypatch):  # noqa: F811
    url = f"/api/media/{disc_media}/assist/grabcut"
    analyst = http.get("/api/me").json()["id"]
    with assist.GRABCUT.slot(analyst):  # the analyst's own call still running
        r = http.post(url, json={"box": BOX})
        assert r.status_code == 429 and "1 running GrabCut for others at a time per user" in r.json()["detail"]
    monkeypatch.setattr(assist.GRABCUT, "wait_s", 0.2)
    with ExitStack() as busy, httpx.Client(base_url=live_server.url, timeout=30, headers=bearer("annotator")) as other:
        for key in range(assist.CONCURRENCY):  # other users' calls fill every slot
            busy.enter_context(assist.GRABCUT.slot(("someone", key)))
        r = other.post(url, json={"box": BOX})
        assert r.status_code == 503 and r.headers["retry-after"] == "5", r.text
    assert http.post(url, json={"box": BOX}).status_code == 200
