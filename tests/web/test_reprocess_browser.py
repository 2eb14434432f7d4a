"""Issue 38 in a real browser (Playwright + /usr/bin/chromium against uvicorn), at 1280x720: re-processing an
image from the viewer keeps its label and names both models; the out-of-domain warning is on screen without
scrolling on the image viewer, the frame viewer and the timeline; a duplicate upload links the media that has it.

Skipped when playwright or /usr/bin/chromium is missing, unless CI is set (then they must run)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from sqlalchemy import update

from app import models
from app.db import make_engine, make_session_factory
from app.risk.render import encode_png
from tests.web.conftest import bearer, encode, synthetic_rgb, wait_job
from tests.web.test_browser import browser, log_in, shot  # noqa: F401  (fixture)
from tests.web.test_reprocess import activate_other_model
from tests.web.test_video_api import make_video

OUTSIDE = {"in_domain": False, "score": 0.9, "threshold": 0.5, "reasons": ["ground scale 14 cm/px above 6 cm/px"],
           "notes": [], "summary": "outside the validated domain: ground scale 14 cm/px above 6 cm/px"}


@pytest.fixture
def small(browser, live_server):  # noqa: F811
    """An analyst's page at 1280x720."""
    context = browser.new_context(viewport={"width": 1280, "height": 720}, base_url=live_server.url)
    page = context.new_page()
    problems: list[str] = []
    page.on("pageerror", lambda exc: problems.append(f"page error: {exc}"))
    log_in(page, "analyst")
    yield page
    context.close()
    assert not problems, problems


def set_domain(settings, prediction_ids: list[int], check: dict) -> None:
    """A real write of the predictions' validated-domain check (as a model with a tighter card would make it)."""
    engine = make_engine(settings.database_url)
    try:
        with make_session_factory(engine)() as session:
            session.execute(update(models.Prediction).where(models.Prediction.id.in_(prediction_ids))
                            .values(domain=check))
            session.commit()
    finally:
        engine.dispose()


def upload_done(http, flight: int, name: str, data: bytes, mime: str, options: dict | None = None) -> dict:
    (item,) = http.post(f"/api/flights/{flight}/media", files=[("files", (name, data, mime))],
                        data={"video": json.dumps(options)} if options else None).json()
    assert wait_job(http.get, item["prediction"]["job"]["id"])["status"] == "done"
    return http.get(f"/api/media/{item['id']}").json()


def on_screen_at_top(page, selector: str) -> None:
    page.wait_for_selector(f"{selector}:not([hidden])")
    box = page.locator(selector).bounding_box()
    assert page.evaluate("() => window.scrollY") == 0
    assert box["height"] > 0 and box["y"] >= 0 and box["y"] + box["height"] <= 720 * 0.4, box


def test_reprocess_in_the_viewer_keeps_the_label_and_names_both_models(small, http, settings):
    c = http
    flight = c.post("/api/flights", json={"name": "reprocess"}).json()["id"]
    media = upload_done(c, flight, "044.jpg", encode(synthetic_rgb()), "image/jpeg")
    ids = np.full((media["height"], media["width"]), 3, np.uint8)
    r = c.post(f"/api/media/{media['id']}/labels", data={"parent": f"prediction:{media['prediction']['id']}"},
               files={"mask": ("m.png", encode_png(ids), "image/png")}, headers=bearer("annotator"))
    assert r.status_code == 201, r.text
    other = activate_other_model(c, settings)
    small.goto(f"/media/{media['id']}")
    small.wait_for_selector("#viewer-app[data-ready=true]")
    small.click("#reprocess")
    small.wait_for_function("() => document.querySelectorAll('#prediction-history li').length === 2"
                            " && document.getElementById('status').textContent.includes('done')", timeout=30_000)
    items = small.locator("#prediction-history li")
    assert "corrected by label v1" in items.nth(0).inner_text()
    assert "shown" in items.nth(1).inner_text() and "corrected" not in items.nth(1).inner_text()
    assert f"model version {other}" in items.nth(1).inner_text()
    assert items.nth(0).inner_text() != items.nth(1).inner_text()
    labels = c.get(f"/api/media/{media['id']}/labels").json()
    assert [lab["version"] for lab in labels] == [1]


def test_domain_warning_on_screen_in_viewer_frame_and_timeline(small, http, settings, tmp_path):
    flight = http.post("/api/flights", json={"name": "domain"}).json()["id"]
    image = upload_done(http, flight, "far.jpg", encode(synthetic_rgb()), "image/jpeg")
    video = upload_done(http, flight, "clip.mp4", make_video(tmp_path / "clip.mp4", frames=16).read_bytes(),
                        "video/mp4", {"rate_fps": 2, "window": 2})
    frame = http.get(f"/api/media/{video['id']}/frames").json()[0]
    video_check = {"frames": 2, "frames_outside": 1, "in_domain": False, "max_score": 0.9,
                   "summary": "1 of 2 frames outside the validated domain (e.g. ground scale 14 cm/px above 6 cm/px)"}
    set_domain(settings, [image["prediction"]["id"], frame["frame_prediction_id"]], OUTSIDE)
    set_domain(settings, [video["prediction"]["id"]], video_check)

    small.goto(f"/media/{image['id']}")
    on_screen_at_top(small, "#domain-banner")
    assert "ground scale 14 cm/px" in small.inner_text("#domain-banner")
    shot(small, "domain-warning-viewer.png")
    small.goto(f"/media/{frame['media_id']}")
    on_screen_at_top(small, "#domain-banner")
    small.goto(f"/media/{video['id']}")
    on_screen_at_top(small, "#domain-banner")
    assert "1 of 2 frames outside" in small.inner_text("#domain-banner")
    shot(small, "domain-warning-timeline.png")


def test_a_duplicate_upload_links_the_media_that_has_it(small, http):
    flight = http.post("/api/flights", json={"name": "twice"}).json()["id"]
    data = encode(synthetic_rgb())
    first = upload_done(http, flight, "044.jpg", data, "image/jpeg")
    small.goto(f"/flights/{flight}")
    small.set_input_files("#file-input", files=[{"name": "044 copy.jpg", "mimeType": "image/jpeg", "buffer": data}])
    link = small.locator("#upload-messages a.duplicate-link")
    link.wait_for()
    assert "already in this flight as 044.jpg" in small.inner_text("#upload-messages")
    link.click()
    small.wait_for_url(f"**/media/{first['id']}")
    assert [m["filename"] for m in http.get(f"/api/flights/{flight}/media").json()] == ["044.jpg"]
