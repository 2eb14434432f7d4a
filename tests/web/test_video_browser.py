"""The video timeline page in a real browser (Playwright + /usr/bin/chromium against uvicorn): the plot draws,
a click on it jumps to a frame, step/raw-vs-remembered work, and the <video> element plays the annotated mp4.

Skipped when playwright or /usr/bin/chromium is missing, unless CI is set (then they must run)."""

from __future__ import annotations

import json

import pytest

from tests.web.conftest import wait_job
from tests.web.test_browser import browser, page, shot  # noqa: F401  (fixtures)
from tests.web.test_video_api import make_video

pytestmark = pytest.mark.video


def test_timeline_page(page, http, tmp_path):  # noqa: F811  (page is logged in as an analyst)
    clip = make_video(tmp_path / "moving.mp4", frames=32).read_bytes()
    fid = http.post("/api/flights", json={"name": "video"}).json()["id"]
    (item,) = http.post(f"/api/flights/{fid}/media", files=[("files", ("moving.mp4", clip, "video/mp4"))],
                        data={"video": json.dumps({"rate_fps": 4, "window": 3})}).json()
    assert wait_job(http.get, item["prediction"]["job"]["id"])["status"] == "done"
    frames = http.get(f"/api/media/{item['id']}/frames").json()
    page.goto(f"/media/{item['id']}")
    page.wait_for_selector("#timeline-app[data-ready=true]", timeout=30_000)
    assert page.locator("#plot polygon").count() == 6
    assert page.get_attribute("#timeline-app", "data-position") == "0"
    page.wait_for_function("() => document.getElementById('layer-risk').naturalWidth > 0")
    assert "table=" in page.get_attribute("#layer-risk", "src")

    box = page.locator("#plot").bounding_box()
    page.mouse.click(box["x"] + box["width"] * 0.76, box["y"] + box["height"] / 2)  # t = 3.04 s of 4 s
    expected = min(range(len(frames)), key=lambda i: abs(frames[i]["t_s"] - 0.76 * 4.0))
    assert expected not in (0, len(frames) - 1)
    position = "() => document.getElementById('timeline-app').dataset.position"
    page.wait_for_function(f"() => ({position})() === '{expected}'")
    shown = f"/media/{frames[expected]['media_id']}/"
    page.wait_for_function(f"() => document.getElementById('layer-risk').src.includes('{shown}')")
    page.click("#step-back")
    page.wait_for_function(f"() => ({position})() === '{expected - 1}'")
    page.focus("#viewport")
    page.keyboard.press("ArrowRight")
    page.wait_for_function(f"() => ({position})() === '{expected}'")
    page.check("#mode-remembered")
    page.wait_for_function("() => document.getElementById('layer-risk').src.includes('remembered.png')")
    assert "remembered" in page.inner_text("#plot-caption")

    src = page.get_attribute("#annotated", "src")
    assert src and src.startswith(f"/api/media/{item['id']}/annotated.mp4")
    page.wait_for_function("() => document.getElementById('annotated').readyState >= 1", timeout=30_000)
    assert page.evaluate("() => document.getElementById('annotated').duration") > 0
    assert page.locator("#download-csv").get_attribute("href").startswith(f"/api/media/{item['id']}/shares.csv")
    shot(page, "timeline.png")
