"""The annotator's inbox in Chromium at 1280x720 (issue 38): the nav's Inbox shows the rejected label with the
reviewer's comment (one click opens the viewer comparing it), the drafts carried to video frames checked and
submitted in one batch, and the unlabelled image at the top of the uncertainty queue one click away; images an
analyst assigns from the flight page's bulk bar are in the annotator's inbox. Real
server on loopback, real SQLite file, the tiny real ONNX model, a synthetic clip.

Skipped when playwright or /usr/bin/chromium is missing, unless CI is set (then they must run)."""

from __future__ import annotations

import httpx
import pytest

from app.risk.render import encode_png
from tests.web.conftest import bearer, encode, wait_job
from tests.web.test_browser import browser, scene, shot  # noqa: F401  (the module-scoped fixture)
from tests.web.test_frame_corrections import ids_of, processed_video
from tests.web.test_frame_propagation import source_label
from tests.web.test_labels_browser import _context, _upload


def _save(http, media_id: int, ids, parent: str) -> dict:
    r = http.post(f"/api/media/{media_id}/labels", data={"parent": parent},
                  files={"mask": ("mask.png", encode_png(ids), "image/png")})
    assert r.status_code == 201, r.text
    return r.json()


@pytest.mark.video
def test_the_inbox_opens_the_rejected_label_and_submits_the_carried_drafts_at_once(browser, live_server,  # noqa: F811
                                                                                 tmp_path):
    _, rejected_media = _upload(live_server, scene(450, 300, seed=3), "rejected.png")
    _, unlabelled = _upload(live_server, scene(450, 300, seed=4), "untouched.png")
    with httpx.Client(base_url=live_server.url, timeout=60, headers=bearer("analyst")) as analyst, \
            httpx.Client(base_url=live_server.url, timeout=60, headers=bearer("annotator")) as annotator:
        pred = analyst.get(f"/api/media/{rejected_media}").json()["prediction"]["id"]
        ids = ids_of(analyst.get(f"/api/media/{rejected_media}/data/classes.png").content).copy()
        ids[40:80, 60:160] = 15
        label = _save(annotator, rejected_media, ids, f"prediction:{pred}")
        annotator.post(f"/api/labels/{label['id']}/submit")
        analyst.post(f"/api/labels/{label['id']}/review", json={"decision": "reject", "comment": "that is a bin"})
        _, video_id, frames = processed_video(analyst.get, analyst.post, tmp_path)
        source = annotator.get(f"/api/media/{frames[4]['media_id']}").json()
        _save(annotator, source["id"], source_label(), f"prediction:{source['prediction']['id']}")
        carried = annotator.post(f"/api/media/{source['id']}/propagate", json={"span": 1}).json()["neighbours"]
        carried_ids = {n["label_id"] for n in carried if n["status"] == "saved"}
        assert carried_ids, carried

    context, page, problems = _context(browser, live_server, "annotator")
    page.set_viewport_size({"width": 1280, "height": 720})
    page.goto("/")
    page.click("#nav-inbox")
    page.wait_for_url("**/inbox")
    row = page.locator(f"#inbox-rejected .inbox-row[data-label-id='{label['id']}']")
    assert "that is a bin" in row.inner_text() and "analyst" in row.inner_text()
    drafts = page.locator("#inbox-drafts .inbox-row")
    assert drafts.count() == len(carried_ids) + 1  # the source frame's own draft too
    checked = {int(b.get_attribute("value")) for b in page.locator("#inbox-drafts .draft-pick:checked").all()}
    assert checked == carried_ids  # the carried drafts start checked, the hand-made one does not
    assert all("carried from t = " in page.locator(f".inbox-row[data-label-id='{i}']").inner_text()
               for i in carried_ids)
    assert page.locator("#inbox-queue .inbox-row").first.get_attribute("data-media-id") == str(unlabelled)
    shot(page, "annotator_inbox.png")

    page.click("#submit-drafts-button")
    page.wait_for_load_state("load")
    page.wait_for_function("(n) => document.querySelectorAll('#inbox-submitted .inbox-row').length === n",
                           arg=len(carried_ids))
    assert page.locator("#inbox-drafts .inbox-row").count() == 1  # only the unchecked one stays a draft
    with httpx.Client(base_url=live_server.url, timeout=60, headers=bearer("annotator")) as annotator:
        states = {n["label_id"]: n for n in annotator.get("/api/inbox").json()["submitted"]}
    assert set(states) == carried_ids

    page.locator(f"#inbox-rejected .inbox-row[data-label-id='{label['id']}'] a.open").click()
    page.wait_for_url(f"**/media/{rejected_media}?compare={label['id']}")
    page.wait_for_selector(f"#viewer-app[data-compare-label='{label['id']}']", timeout=60_000)
    page.goto("/inbox")
    page.locator("#inbox-queue .inbox-row a.open").first.click()
    page.wait_for_url(f"**/media/{unlabelled}?order=uncertainty")
    context.close()
    assert not problems, problems


def test_images_assigned_on_the_flight_page_are_in_the_annotators_inbox(browser, live_server):  # noqa: F811
    flight, first = _upload(live_server, scene(300, 200, seed=5), "first.png")
    with httpx.Client(base_url=live_server.url, timeout=60, headers=bearer("analyst")) as analyst:
        (item,) = analyst.post(f"/api/flights/{flight}/media", files=[
            ("files", ("second.png", encode(scene(300, 200, seed=6), "PNG"), "image/png"))]).json()
        assert wait_job(analyst.get, item["prediction"]["job"]["id"], timeout=240)["status"] == "done"
    context, page, problems = _context(browser, live_server, "analyst")
    page.goto(f"/flights/{flight}")
    page.wait_for_selector(f".thumb[data-media-id='{item['id']}']")
    page.click("#bulk-all")
    page.fill("#bulk-assignee", "annotator")
    page.click("#bulk-assign")
    page.wait_for_selector("#upload-messages li.ok:has-text('Assign to annotator: 2 of 2 done')")
    page.wait_for_selector(f".thumb[data-media-id='{first}'] .badge.assignee:has-text('annotator')")
    context.close()

    context2, page, problems2 = _context(browser, live_server, "annotator")
    page.set_viewport_size({"width": 1280, "height": 720})
    page.goto("/inbox")
    rows = page.locator("#inbox-assigned .inbox-row")
    assert [r.get_attribute("data-media-id") for r in rows.all()] == [str(first), str(item["id"])]
    assert page.locator("#inbox-queue .inbox-row").count() == 0  # assigned images leave the open queue
    rows.first.locator("a.open").click()
    page.wait_for_url(f"**/media/{first}")
    context2.close()
    assert not problems and not problems2, (problems, problems2)
