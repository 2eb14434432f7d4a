"""One key map, told by `?`: the help overlay lists the page's keys (and the editor's while it is open), and
keys keep working after a button was clicked (on the timeline, the arrows after clicking step)."""

from __future__ import annotations

import json

import pytest

from tests.web.conftest import encode, synthetic_rgb, wait_job
from tests.web.test_browser import browser, page  # noqa: F401  (fixtures)
from tests.web.test_video_api import make_video


def test_question_mark_shows_the_keys_of_the_viewer_and_the_editor(page, http):  # noqa: F811
    fid = http.post("/api/flights", json={"name": "keys"}).json()["id"]
    (item,) = http.post(f"/api/flights/{fid}/media",
                        files=[("files", ("k.png", encode(synthetic_rgb(300, 200), "PNG"), "image/png"))]).json()
    assert wait_job(http.get, item["prediction"]["job"]["id"])["status"] == "done"
    page.goto(f"/media/{item['id']}")
    page.wait_for_selector("#viewer-app[data-ready=true]")
    page.focus("#viewport")
    page.keyboard.press("?")
    page.wait_for_selector("#key-help[open]")
    text = page.inner_text("#key-help")
    assert "swipe compare" in text and "previous / next image" in text and "superpixel wand" in text
    page.keyboard.press("Escape")
    page.wait_for_selector("#key-help:not([open])", state="attached")
    before = page.is_checked("#toggle-class")
    page.keyboard.press("1")  # the layer keys work once the overlay is closed
    page.wait_for_function(f"() => document.getElementById('toggle-class').checked === {str(not before).lower()}")

@pytest.mark.video
def test_timeline_arrows_work_after_clicking_step(page, http, tmp_path):  # noqa: F811
    clip = make_video(tmp_path / "keys.mp4", frames=32).read_bytes()
    fid = http.post("/api/flights", json={"name": "video keys"}).json()["id"]
    (item,) = http.post(f"/api/flights/{fid}/media", files=[("files", ("keys.mp4", clip, "video/mp4"))],
                        data={"video": json.dumps({"rate_fps": 4, "window": 3})}).json()
    assert wait_job(http.get, item["prediction"]["job"]["id"])["status"] == "done"
    page.goto(f"/media/{item['id']}")
    page.wait_for_selector("#timeline-app[data-ready=true]", timeout=30_000)
    position = "() => document.getElementById('timeline-app').dataset.position"
    page.click("#step-forward")
    page.wait_for_function(f"() => ({position})() === '1'")
    page.keyboard.press("ArrowRight")  # focus is still on the step button
    page.wait_for_function(f"() => ({position})() === '2'")
    page.keyboard.press("ArrowLeft")
    page.wait_for_function(f"() => ({position})() === '1'")
    page.keyboard.press("?")
    page.wait_for_selector("#key-help[open]")
    assert "raw or remembered risk" in page.inner_text("#key-help")
