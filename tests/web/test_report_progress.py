"""A report's build progress (issue 38): gather calls its progress callback before each media and once they are
done; a report requested with ``progress=TOKEN`` is tracked under the caller and the token (GET
/api/report-progress/{token}: done of total, the stage, finished), visible to no one else; the flight page's
HTML link builds the report with that progress shown, then opens it. Real app and server, real SQLite file,
the tiny real ONNX model."""

from __future__ import annotations

import httpx

from app.db import make_engine, make_session_factory
from app.services import reports
from app.storage import Storage
from tests.web.conftest import bearer, encode, synthetic_rgb, wait_job
from tests.web.test_browser import browser  # noqa: F401  (the module-scoped fixture)
from tests.web.test_labels_browser import _context


def _flight(c, n: int = 2) -> int:
    fid = c.post("/api/flights", json={"name": "progress"}, headers=bearer("analyst")).json()["id"]
    for k in range(n):
        (item,) = c.post(f"/api/flights/{fid}/media", headers=bearer("analyst"), files=[
            ("files", (f"p{k}.png", encode(synthetic_rgb(120 + 8 * k, 80), "PNG"), "image/png"))]).json()
        job = wait_job(lambda p: c.get(p, headers=bearer("analyst")), item["prediction"]["job"]["id"])
        assert job["status"] == "done", job
    return fid


def test_gather_steps_through_the_media_and_the_route_tracks_the_token(app_client, settings):
    c = app_client
    fid = _flight(c)
    engine = make_engine(settings.database_url)
    steps: list[tuple[int, int, str]] = []
    try:
        with make_session_factory(engine)() as session:
            reports.gather(session, Storage(settings.files_dir), fid, progress=lambda *s: steps.append(s))
    finally:
        engine.dispose()
    assert steps == [(0, 2, "image 1 of 2: p0.png"), (1, 2, "image 2 of 2: p1.png"),
                     (2, 2, "reviews, corrections, audit trail and the SORA sections")]

    token = "tok-12345678"
    assert c.get(f"/api/report-progress/{token}", headers=bearer("analyst")).json()["started"] is False
    r = c.get(f"/api/flights/{fid}/report.html?progress={token}", headers=bearer("analyst"))
    assert r.status_code == 200 and "Ground-risk evidence report" in r.text
    state = c.get(f"/api/report-progress/{token}", headers=bearer("analyst")).json()
    assert (state["started"], state["done"], state["total"], state["stage"], state["finished"]) == (
        True, 2, 2, "done", True)
    assert state["elapsed_s"] >= 0
    assert c.get(f"/api/report-progress/{token}", headers=bearer("regulator")).json()["started"] is False  # not theirs
    assert c.get(f"/api/report-progress/{token}", headers=bearer("annotator")).status_code == 403
    bad = c.get(f"/api/flights/{fid}/report.json?progress=no", headers=bearer("analyst"))
    assert bad.status_code == 422 and "progress" in bad.json()["detail"]


def test_the_flight_page_builds_the_report_with_its_progress_then_opens_it(browser, live_server):  # noqa: F811
    with httpx.Client(base_url=live_server.url, timeout=60) as c:
        fid = _flight(c)
    context, page, problems = _context(browser, live_server, "analyst")
    page.goto(f"/flights/{fid}")
    page.evaluate("""() => { window.seen = []; const box = document.getElementById('report-progress');
      new MutationObserver(() => window.seen.push(box.innerText)).observe(box, {subtree: true, childList: true,
        characterData: true}); }""")
    with context.expect_page() as opened:
        page.click("#report-links a[data-report=html]")
    report = opened.value  # opened on the click, blank until the report is built
    report.wait_for_url(lambda url: url.startswith("blob:"), timeout=60_000)
    report.wait_for_load_state()
    assert report.url.startswith("blob:") and "Ground-risk evidence report" in report.inner_text("h1")
    page.wait_for_selector("#report-progress[data-state=done]")
    assert page.is_visible("#report-progress") and "Report built" in page.inner_text("#report-progress")
    seen = page.evaluate("() => window.seen")
    assert seen and seen[0].strip().startswith("Building the report"), seen
    state = page.evaluate("(t) => fetch(`/api/report-progress/${t}`).then((r) => r.json())",
                          page.get_attribute("#report-progress", "data-token"))
    assert (state["done"], state["total"], state["finished"]) == (2, 2, True)  # the build the page asked for
    context.close()
    assert not problems, problems
