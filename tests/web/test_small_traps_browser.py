"""Issue 38's small traps in Chromium at 1280x720 (Playwright + /usr/bin/chromium against uvicorn): a double
click on Create makes one flight; the token form says the expiry the token gets; the editor's `?` help closes on
Esc, lets clicks through and opens at its top; Accept/Reject are on screen above the image and the compare
highlight is magenta, not level 0's blue; the regulator's check prints no "null", re-checks the hash chain on
demand and says when a PDF was superseded.

Skipped when playwright or /usr/bin/chromium is missing, unless CI is set (then they must run)."""

from __future__ import annotations

from datetime import UTC, datetime

import cv2
import httpx
import numpy as np
import pytest

from tests.web.conftest import bearer
from tests.web.test_browser import browser, log_in, scene  # noqa: F401  (the module-scoped fixture)
from tests.web.test_labels_browser import _upload


@pytest.fixture
def at_720(browser, live_server):  # noqa: F811
    """new_page(role): a logged-in page at 1280x720; page errors fail the test."""
    contexts, problems = [], []

    def new_page(role: str):
        context = browser.new_context(viewport={"width": 1280, "height": 720}, base_url=live_server.url)
        contexts.append(context)
        page = context.new_page()
        page.on("pageerror", lambda exc: problems.append(f"page error: {exc}"))
        log_in(page, role)
        return page

    yield new_page
    for c in contexts:
        c.close()
    assert not problems, problems


def in_view(page, selector: str) -> bool:
    box = page.locator(selector).bounding_box()
    return box is not None and box["y"] >= 0 and box["y"] + box["height"] <= 720 and box["x"] + box["width"] <= 1280


def test_a_double_click_on_create_makes_one_flight(at_720, live_server):
    page = at_720("analyst")
    page.goto("/")
    page.fill("#new-flight [name=name]", "double click")
    page.dblclick("#new-flight [type=submit]")
    page.wait_for_url("**/flights/*")
    with httpx.Client(base_url=live_server.url, headers=bearer("analyst")) as c:
        page.wait_for_timeout(500)  # a second request, had one gone, is answered by now
        assert [f["name"] for f in c.get("/api/flights").json()].count("double click") == 1
    assert page.get_attribute("#regulator-view", "href") == page.url.split(live_server.url)[1].replace(
        "/flights/", "/regulator/flights/")


def test_the_token_form_says_the_expiry_the_token_gets(at_720):
    page = at_720("analyst")
    page.goto("/account")
    page.fill("#token-days", "90")
    preview = page.inner_text("#token-expiry")
    assert "when this browser session ends" in preview  # 90 days outlast the 12 h session
    page.click("#token-create")
    page.wait_for_selector("#token-secret:not([hidden])")
    made = page.inner_text("#token-secret").split("expires ", 1)[1].split(" UTC")[0]
    shown = preview.split("expire ", 1)[1].split(" UTC")[0]
    gap = datetime.fromisoformat(made) - datetime.fromisoformat(shown)
    assert abs(gap.total_seconds()) <= 60, (preview, made)
    page.fill("#token-days", "0")
    page.fill("#token-days", "1")
    assert "when this browser session ends" in page.inner_text("#token-expiry")  # 1 day > 12 h too
    ends = datetime.fromisoformat(page.get_attribute("#tokens-app", "data-session-ends")).replace(tzinfo=UTC)
    assert 11.9 < (ends - datetime.now(UTC)).total_seconds() / 3600 <= 12.01


def test_editor_help_closes_on_escape_lets_clicks_through_and_opens_at_its_top(at_720, live_server):
    _, media_id = _upload(live_server, scene(600, 400, seed=5), "help.png")
    page = at_720("annotator")
    page.goto(f"/media/{media_id}")
    page.wait_for_selector("#viewer-app[data-ready=true]", timeout=60_000)
    page.focus("#viewport")
    page.keyboard.press("e")
    page.wait_for_selector("#viewer-app[data-editor-ready=true]", timeout=60_000)
    page.keyboard.press("?")
    page.wait_for_selector("#key-help[open]")
    assert page.evaluate("() => document.getElementById('key-help').scrollTop") == 0
    assert in_view(page, "#key-help h2") and "Mask editor" in page.inner_text("#key-help")
    page.keyboard.press("Escape")
    page.wait_for_selector("#key-help:not([open])", state="attached")
    assert page.get_attribute("#viewer-app", "data-editor-ready") == "true"  # Esc closed only the help

    page.keyboard.press("?")
    page.wait_for_selector("#key-help[open]")
    before = page.is_checked("#toggle-class")
    page.click("#toggle-class")  # a control outside the help: the click goes through and closes it
    assert page.is_checked("#toggle-class") != before
    page.wait_for_selector("#key-help:not([open])", state="attached")


def _diff_pixel(page) -> list[int]:
    return page.evaluate("""() => { const img = document.getElementById('layer-diff');
      const c = document.createElement('canvas'); c.width = img.naturalWidth; c.height = img.naturalHeight;
      const ctx = c.getContext('2d'); ctx.drawImage(img, 0, 0);
      const d = ctx.getImageData(0, 0, c.width, c.height).data;
      for (let i = 0; i < d.length; i += 4) if (d[i + 3]) return [d[i], d[i + 1], d[i + 2]];
      return null; }""")


def test_accept_and_reject_are_on_screen_and_the_compare_highlight_is_not_level_0_blue(at_720, live_server):
    _, media_id = _upload(live_server, scene(600, 400, seed=7), "review.png")
    with httpx.Client(base_url=live_server.url, timeout=60, headers=bearer("annotator")) as http:
        pred = http.get(f"/api/media/{media_id}").json()["prediction"]["id"]
        ids = cv2.imdecode(np.frombuffer(http.get(f"/api/media/{media_id}/data/classes.png").content, np.uint8),
                           cv2.IMREAD_UNCHANGED)
        ids[40:90, 100:220] = 15
        label = http.post(f"/api/media/{media_id}/labels", data={"parent": f"prediction:{pred}"},
                          files={"mask": ("m.png", cv2.imencode(".png", ids)[1].tobytes(), "image/png")}).json()
        assert http.post(f"/api/labels/{label['id']}/submit").json()["status"] == "submitted"
    page = at_720("analyst")
    page.goto(f"/media/{media_id}")
    page.wait_for_selector("#review-bar:not([hidden])", timeout=60_000)
    assert in_view(page, "#review-accept") and in_view(page, "#review-reject")
    assert "v1 by annotator awaits your review" in page.inner_text("#review-bar")
    page.focus("#viewport")
    page.keyboard.press("d")
    page.wait_for_function("() => document.getElementById('viewer-app').dataset.compareLabel !== undefined"
                           " && !document.getElementById('layer-diff').hidden")
    assert _diff_pixel(page) == [255, 0, 255]
    page.fill("#review-comment", "people added, fine")
    page.click("#review-accept")
    page.wait_for_selector("#review-bar[hidden]", state="attached")
    with httpx.Client(base_url=live_server.url, headers=bearer("analyst")) as http:
        (got,) = http.get(f"/api/media/{media_id}/labels").json()
    assert got["status"] == "accepted" and got["review_comment"] == "people added, fine"


def test_the_regulator_check_prints_no_null_rechecks_the_chain_and_names_the_newer_report(at_720, live_server,
                                                                                         tmp_path):
    pytest.importorskip("weasyprint")
    flight, _ = _upload(live_server, scene(300, 200, seed=2), "evidence.png")
    with httpx.Client(base_url=live_server.url, timeout=120, headers=bearer("regulator")) as http:
        first = http.get(f"/api/flights/{flight}/report.pdf")
        assert first.status_code == 200, first.text
        second = http.get(f"/api/flights/{flight}/report.pdf").content
        newest = http.get("/api/audit", params={"object_type": "flight", "object_id": str(flight)}).json()
    (tmp_path / "old.pdf").write_bytes(first.content)
    (tmp_path / "new.pdf").write_bytes(second)
    issue = max(e["id"] for e in newest if e["action"] == "report.issue")
    page = at_720("regulator")
    page.goto("/regulator")
    page.wait_for_selector("#verify-app[data-ready=true]")
    page.set_input_files("#verify-file", str(tmp_path / "old.pdf"))
    page.wait_for_selector("#verify-verdict")
    text = page.inner_text("#verify-result")
    assert "valid" in text and "null" not in text
    assert f"Superseded by report {issue}" in page.inner_text("#verify-superseded")
    page.set_input_files("#verify-file", str(tmp_path / "new.pdf"))
    page.wait_for_function("() => !document.getElementById('verify-superseded')"
                           " && document.getElementById('verify-verdict').textContent.includes('new.pdf')")
    assert "null" not in page.inner_text("#verify-result")
    page.click("#audit-recheck")
    page.wait_for_function("() => document.getElementById('audit-chain').textContent.includes('checked')")
    assert "is intact" in page.inner_text("#audit-chain") and page.get_attribute("#audit-chain", "class") == "ok"
