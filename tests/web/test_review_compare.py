"""Annotators never lose an edit, reviewers see what a correction changed (issue 18): the editor's autosaved
draft (offered back after a reload, restored as one undoable step, cleared by a save; over an older version it
says so), the viewer's Compare mode (the label's changed pixels against its prediction, at the viewer's zoom,
with the classes under the pointer) and the review inbox of submitted labels, video frames included."""

from __future__ import annotations

import time

import cv2
import httpx
import numpy as np
import pytest

from tests.web.conftest import bearer
from tests.web.test_browser import browser, scene, shot  # noqa: F401  (the module-scoped fixture)
from tests.web.test_frame_corrections import ids_of, processed_video
from tests.web.test_labels_api import api, as_, prediction_ids, save, upload  # noqa: F401  (the fixture)
from tests.web.test_labels_browser import LABELS_SHA, _context, _drag, _hash, _open_editor, _upload

DRAFT_EDITED = """async (n) => { const d = await window.groundrisk.editor.drafts.load();
  return n === null ? d === null : Boolean(d && d.edited === n); }"""


def _wait_for_draft(page, edited: int | None, timeout_s: float = 15) -> None:
    """Until the stored draft has `edited` pixels (None: until none is stored). Polled with evaluate, which awaits
    DRAFT_EDITED's promise: wait_for_function takes the promise itself for a truthy answer and returns at once."""
    deadline = time.monotonic() + timeout_s
    while not page.evaluate(DRAFT_EDITED, edited):
        assert time.monotonic() < deadline, f"no stored draft with edited={edited} after {timeout_s} s"
        page.wait_for_timeout(100)


def _edited(page) -> int:
    return int(page.get_attribute("#viewer-app", "data-edited"))


def _reload_into_editor(page, media_id):
    page.once("dialog", lambda d: d.accept())  # the unsaved-edit prompt of beforeunload: leave anyway
    page.reload()
    page.wait_for_url(f"**/media/{media_id}*")
    page.wait_for_selector("#viewer-app[data-ready=true]", timeout=60_000)
    page.focus("#viewport")
    page.keyboard.press("e")
    page.wait_for_selector("#viewer-app[data-editor-ready=true]", timeout=60_000)


def test_draft_survives_a_reload_restores_as_one_undo_and_is_cleared_by_save(browser, live_server):  # noqa: F811
    _, media_id = _upload(live_server, scene(450, 300, seed=5), "draft.png")
    context, page, problems = _context(browser, live_server, "annotator")
    _open_editor(page, media_id)
    assert page.is_hidden("#draft-offer")  # nothing stored yet
    original = page.evaluate(LABELS_SHA)
    page.keyboard.press("1")  # class 15 (person)
    page.keyboard.press("5")
    _drag(page, [(300, 300), (600, 320), (500, 450)])
    painted, edited = page.evaluate(LABELS_SHA), _edited(page)
    assert edited > 0 and painted != original
    _wait_for_draft(page, edited)  # autosaved, not saved

    _reload_into_editor(page, media_id)
    page.wait_for_selector("#draft-offer:not([hidden])")
    assert page.get_attribute("#viewer-app", "data-draft-offer") == "same"
    assert "Restore unsaved edits from" in page.inner_text("#draft-restore")
    assert page.evaluate(LABELS_SHA) == original and _edited(page) == 0  # offered, never silently applied
    shot(page, "draft_offer.png")
    page.click("#draft-restore")
    page.wait_for_selector("#editor-msg .ok:has-text('restored the unsaved edits')")
    assert page.is_hidden("#draft-offer")
    assert page.evaluate(LABELS_SHA) == painted and _edited(page) == edited  # exactly the painted pixels, dirty
    assert page.evaluate("() => window.groundrisk.editor.undoDepth()") == 1  # one undoable step
    page.keyboard.press("Control+z")
    assert page.evaluate(LABELS_SHA) == original and _edited(page) == 0
    _wait_for_draft(page, None)  # nothing unsaved: no draft
    page.keyboard.press("Control+Shift+z")
    assert page.evaluate(LABELS_SHA) == painted
    page.click("#save")
    page.wait_for_selector("#editor-msg .ok:has-text('saved v1')")
    assert page.evaluate(DRAFT_EDITED, None)  # a save deletes the draft
    _reload_into_editor(page, media_id)
    assert page.is_hidden("#draft-offer") and page.evaluate(LABELS_SHA) == painted  # v1 is the head now

    # a draft over v1, then someone saves v2: the draft is offered as based on an older version
    page.keyboard.press("9")  # roof
    _drag(page, [(250, 550), (450, 560)])
    stroke = page.evaluate(LABELS_SHA)
    _wait_for_draft(page, _edited(page))
    with httpx.Client(base_url=live_server.url, headers=bearer("analyst")) as http:
        (v1,) = http.get(f"/api/media/{media_id}/labels").json()
        ids = ids_of(http.get(f"/api/labels/{v1['id']}.png").content)
        ids[:10, :] = 2  # dirt along the top: not where the draft painted
        r = http.post(f"/api/media/{media_id}/labels", data={"parent": f"label:{v1['id']}"},
                      files={"mask": ("m.png", cv2.imencode(".png", ids)[1].tobytes(), "image/png")})
        assert r.status_code == 201, r.text
    _reload_into_editor(page, media_id)
    page.wait_for_selector("#draft-offer:not([hidden])")
    assert page.get_attribute("#viewer-app", "data-draft-offer") == "older"
    assert "based on an older version (v1)" in page.inner_text("#draft-text")
    assert page.evaluate(LABELS_SHA) == _hash(ids)  # v2 as saved
    page.click("#draft-restore")
    page.wait_for_selector("#editor-msg .ok:has-text('restored')")
    labels = np.array(page.evaluate("() => Array.from(window.groundrisk.editor.labels())"), np.uint8)
    labels = labels.reshape(ids.shape)
    assert (labels[:10] == 2).all()  # v2's change is kept
    assert np.count_nonzero(labels != ids) == _edited(page) > 0  # and the draft's own stroke is carried onto it
    assert page.evaluate(LABELS_SHA) != stroke
    context.close()
    assert not problems, problems


def test_a_draft_edited_just_before_leaving_is_kept(browser, live_server):  # noqa: F811
    """Reloading before the throttled autosave stored the edit, with an encode slower than the page's unload: page
    hide stores the map raw, the write issued within the event (an unloading page runs no later task)."""
    _, media_id = _upload(live_server, scene(450, 300, seed=7), "leaving.png")
    context, page, problems = _context(browser, live_server, "annotator")
    _open_editor(page, media_id)
    original = page.evaluate(LABELS_SHA)
    page.evaluate("() => { const a = window.groundrisk.editor.autosave; a.delay = a.interval = 3_600_000; }")
    page.evaluate("""() => { const d = window.groundrisk.editor.drafts, encode = d.encode;  // a big map, a busy CPU
      d.encode = (...args) => new Promise((r) => setTimeout(() => r(encode(...args)), 10_000)); }""")
    page.keyboard.press("1")  # class 15 (person)
    page.keyboard.press("5")
    _drag(page, [(300, 300), (600, 320), (500, 450)])
    painted, edited = page.evaluate(LABELS_SHA), _edited(page)
    assert edited > 0 and painted != original
    assert page.evaluate(DRAFT_EDITED, None)  # the throttled autosave has stored nothing
    _reload_into_editor(page, media_id)
    page.wait_for_selector("#draft-offer:not([hidden])")
    assert page.get_attribute("#viewer-app", "data-draft-offer") == "same"
    assert page.evaluate(LABELS_SHA) == original and _edited(page) == 0
    page.click("#draft-restore")
    page.wait_for_selector("#editor-msg .ok:has-text('restored the unsaved edits')")
    assert page.evaluate(LABELS_SHA) == painted and _edited(page) == edited  # every painted pixel
    assert page.evaluate("() => window.groundrisk.editor.undoDepth()") == 1
    context.close()
    assert not problems, problems


DIFF_PIXELS_JS = """() => { const img = document.getElementById('layer-diff');
  const c = document.createElement('canvas'); c.width = img.naturalWidth; c.height = img.naturalHeight;
  const ctx = c.getContext('2d'); ctx.drawImage(img, 0, 0);
  const d = ctx.getImageData(0, 0, c.width, c.height).data; let n = 0;
  for (let i = 3; i < d.length; i += 4) n += d[i] > 0; return [n, c.width, c.height, img.hidden]; }"""


def _submitted_image(http, media_id: int, pred: np.ndarray, pred_id: int) -> dict:
    ids = pred.copy()
    ids[40:90, 100:220] = 15  # people the model did not see
    ids[200:230, :] = 255  # and a strip left unlabelled
    r = http.post(f"/api/media/{media_id}/labels", data={"parent": f"prediction:{pred_id}"},
                  headers=bearer("annotator"),
                  files={"mask": ("m.png", cv2.imencode(".png", ids)[1].tobytes(), "image/png")})
    assert r.status_code == 201, r.text
    return http.post(f"/api/labels/{r.json()['id']}/submit", headers=bearer("annotator")).json()


def _with_submitted_label(live_server, seed: int, name: str) -> tuple[int, np.ndarray, dict]:
    """A 450 x 300 scene uploaded and predicted, and a submitted label over it: (media id, predicted ids, label)."""
    _, media_id = _upload(live_server, scene(450, 300, seed=seed), name)
    with httpx.Client(base_url=live_server.url, timeout=60, headers=bearer("analyst")) as http:
        media = http.get(f"/api/media/{media_id}").json()
        pred = ids_of(http.get(f"/api/media/{media_id}/data/classes.png").content)
        return media_id, pred, _submitted_image(http, media_id, pred, media["prediction"]["id"])


def test_compare_shows_the_changed_pixels_at_the_viewers_zoom(browser, live_server):  # noqa: F811
    media_id, pred, label = _with_submitted_label(live_server, 6, "compare.png")
    diff = httpx.get(f"{live_server.url}/api/labels/{label['id']}/diff.png", headers=bearer("analyst"), timeout=60)
    changed = round(label["changed_share"] * 450 * 300)
    assert int(diff.headers["x-changed-pixels"]) == changed > 0
    context, page, problems = _context(browser, live_server, "analyst")
    page.goto("/review")
    row = page.locator(f".inbox-item[data-label-id='{label['id']}']")
    assert "compare.png" in row.inner_text() and "annotator" in row.inner_text()
    row.locator(".open-review").click()  # opens the viewer comparing the label with the prediction
    page.wait_for_url(f"**/media/{media_id}?compare={label['id']}")
    page.wait_for_selector(f"#viewer-app[data-compare-label='{label['id']}']", timeout=60_000)
    n, w, h, hidden = page.evaluate(DIFF_PIXELS_JS)
    assert (n, w, h, hidden) == (changed, 450, 300, False)
    assert int(page.get_attribute("#viewer-app", "data-compare-changed")) == changed
    assert f"{100 * label['changed_share']:.2f}% changed" in page.inner_text("#compare-share")
    assert page.is_visible(".label-version .accept")  # the reviewer decides right here

    page.keyboard.press("+")  # zoomed in, the layer stays on its pixels: hover one the label changed
    page.keyboard.press("+")
    page.wait_for_timeout(300)
    box = page.locator("#viewport").bounding_box()
    sx, sy = page.evaluate("([x, y]) => window.groundrisk.viewer.toView(x, y)", [160.5, 65.5])
    page.mouse.move(box["x"] + sx, box["y"] + sy)
    before = pred[65, 160]
    text = page.inner_text("#readout")
    if before != 15:
        assert "changed:" in text and "→ 15 person" in text, text
    page.mouse.move(box["x"] + sx, box["y"] + sy + 40 * page.evaluate("() => window.groundrisk.viewer.view().scale"))
    assert page.inner_text("#readout").endswith("· unchanged")  # (160, 105): the label kept the prediction
    shot(page, "review_compare.png")
    page.keyboard.press("d")  # off
    assert page.evaluate(DIFF_PIXELS_JS)[3] is True
    page.fill("#review-comment", "people added")
    page.click(".label-version .accept")
    page.wait_for_selector(".label-version .badge.accepted")
    page.goto("/review")
    assert page.locator(f".inbox-item[data-label-id='{label['id']}']").count() == 0  # accepted: out of the inbox
    context.close()
    assert not problems, problems


def _readout_at(page, x: float, y: float, wanted: str, timeout_s: float = 20) -> str:
    """The readout with the pointer on image point (x, y), once it holds ``wanted`` (the readout grids load
    after the view changes; the pointer is moved by a fraction of a pixel to read again)."""
    box = page.locator("#viewport").bounding_box()
    deadline = time.monotonic() + timeout_s
    nudge = 0.0
    while True:
        sx, sy = page.evaluate("([x, y]) => window.groundrisk.viewer.toView(x, y)", [x, y])
        page.mouse.move(box["x"] + sx + nudge, box["y"] + sy)
        text = page.inner_text("#readout")
        if wanted in text or time.monotonic() > deadline:
            return text
        nudge = 0.2 - nudge
        page.wait_for_timeout(100)


TWIN_PIXEL_JS = """([x, y]) => { const c = document.getElementById('twin-label');
  return Array.from(c.getContext('2d').getImageData(x, y, 1, 1).data); }"""


def test_side_by_side_shows_prediction_and_label_panned_together(browser, live_server):  # noqa: F811
    media_id, pred, label = _with_submitted_label(live_server, 7, "side.png")
    context, page, problems = _context(browser, live_server, "analyst")
    page.goto(f"/media/{media_id}")
    page.wait_for_selector("#viewer-app[data-ready=true]", timeout=60_000)
    page.wait_for_selector("#compare-row:not([hidden])")
    wide = page.locator("#viewport").bounding_box()["width"]
    page.focus("#viewport")
    page.keyboard.press("v")
    page.wait_for_selector(f"#twin[data-label-id='{label['id']}']", timeout=30_000)
    left, right = page.locator("#viewport").bounding_box(), page.locator("#twin").bounding_box()
    assert right["x"] >= left["x"] + left["width"] and abs(right["width"] - left["width"]) < 2
    assert left["width"] < 0.6 * wide  # the image column is shared
    assert page.is_visible("#left-caption") and f"v{label['version']} submitted" in page.inner_text("#twin-caption")
    page.wait_for_function("() => document.getElementById('layer-class').src.includes('source=prediction')")
    assert page.is_visible("#layer-class") and page.input_value("#source-select") == "prediction"
    assert page.is_hidden("#layer-risk") and page.is_hidden("#layer-confidence")  # the classes alone
    person = page.evaluate("() => JSON.parse(document.getElementById('taxonomy').textContent).classes[15].color")
    assert page.evaluate(TWIN_PIXEL_JS, [150, 60]) == [*person, 255]  # the people the label added
    assert page.evaluate(TWIN_PIXEL_JS, [10, 210])[3] == 0  # its unlabelled strip stays clear
    x, y = 300, 150  # elsewhere the label kept the prediction's class
    assert page.evaluate(TWIN_PIXEL_JS, [x, y])[:3] == page.evaluate(
        "(id) => JSON.parse(document.getElementById('taxonomy').textContent).classes[id].color", int(pred[y, x]))
    page.keyboard.press("+")  # zoom on the left: the twin follows
    page.wait_for_timeout(200)
    assert page.evaluate("() => document.getElementById('twin-stage').style.transform"
                         " === document.getElementById('stage').style.transform")
    assert "scale(" in page.evaluate("() => document.getElementById('twin-stage').style.transform")
    # the readout on the left says, per layer, what the prediction has and what the label makes of it (issue 38)
    names = page.evaluate("() => JSON.parse(document.getElementById('taxonomy').textContent).classes.map(c => c.name)")
    added = _readout_at(page, 150.5, 60.5, "prediction → v1")
    if pred[60, 150] != 15:
        assert f"class {pred[60, 150]} {names[pred[60, 150]]} → 15 person" in added and "→ 5 " in added, added
    kept = _readout_at(page, 300.5, 150.5, "prediction → v1")
    assert f"class same ({pred[150, 300]} {names[pred[150, 300]]})" in kept, kept
    assert "unlabelled (the prediction stays)" in _readout_at(page, 225.5, 215.5, "v1: unlabelled")
    shot(page, "review_side_by_side.png")
    page.keyboard.press("v")  # off: the map of record again, one pane
    page.wait_for_selector("#twin", state="hidden")
    assert page.input_value("#source-select") == "record" and not page.is_visible("#layer-class")
    assert page.is_visible("#layer-risk")  # the layers shown before
    context.close()
    assert not problems, problems


@pytest.mark.video
def test_inbox_lists_submitted_images_and_frames_and_is_for_reviewers(api, tmp_path):  # noqa: F811
    get = lambda path, **kw: api.get(path, **as_("analyst"), **kw)  # noqa: E731
    post = lambda path, **kw: api.post(path, **as_("analyst"), **kw)  # noqa: E731
    _, image_id, pred_id = upload(api, "field.png")
    pred = prediction_ids(api, image_id)
    ids = pred.copy()
    ids[10:30, 10:50] = 15
    image_label = save(api, image_id, ids, f"prediction:{pred_id}").json()
    _, video_id, frames = processed_video(get, post, tmp_path)
    fm = get(f"/api/media/{frames[2]['media_id']}").json()
    fpred = ids_of(get(f"/api/media/{fm['id']}/data/classes.png").content)
    fids = fpred.copy()
    fids[:30] = 9
    frame_label = save(api, fm["id"], fids, f"prediction:{fm['prediction']['id']}").json()
    assert get("/api/review-inbox").json() == []  # drafts await their author, not a review
    for lab in (image_label, frame_label):
        assert api.post(f"/api/labels/{lab['id']}/submit", **as_("annotator")).json()["status"] == "submitted"

    inbox = get("/api/review-inbox").json()
    assert [i["label_id"] for i in inbox] == [frame_label["id"], image_label["id"]]  # newest first
    frame_item, image_item = inbox
    assert frame_item["kind"] == "frame" and frame_item["frame"] == {
        "video_media_id": video_id, "video_filename": "moving.mp4", "index": frames[2]["index"],
        "t_s": frames[2]["t_s"]}
    assert frame_item["url"] == f"/media/{fm['id']}?compare={frame_label['id']}"
    assert (image_item["kind"], image_item["filename"], image_item["author"], image_item["frame"]) == (
        "image", "field.png", "annotator", None)
    assert image_item["changed_share"] == pytest.approx(image_label["changed_share"])
    diff = get(f"/api/labels/{frame_label['id']}/diff.png")
    rgba = cv2.imdecode(np.frombuffer(diff.content, np.uint8), cv2.IMREAD_UNCHANGED)
    changed = rgba[..., 3] > 0
    assert int(diff.headers["x-changed-pixels"]) == np.count_nonzero(changed) == round(
        frame_label["changed_share"] * fm["width"] * fm["height"])
    bgra = rgba[changed]  # OpenCV reads B, G, R, A: B = 255, G = the label's class, R = the prediction's
    assert (bgra[:, 0] == 255).all() and (bgra[:, 1] == fids[changed]).all() and (bgra[:, 2] == fpred[changed]).all()
    assert not (rgba[~changed] != 0).any()

    html = api.get("/review", headers={"accept": "text/html"} | bearer("analyst")).text
    assert f'data-label-id="{frame_label["id"]}"' in html and f'data-label-id="{image_label["id"]}"' in html
    assert "moving.mp4" in html and "field.png" in html and 'id="nav-review"' in html
    r = api.post(f"/api/labels/{image_label['id']}/review", json={"decision": "accept", "comment": "ok"},
                 **as_("analyst"))
    assert r.status_code == 200, r.text
    assert [i["label_id"] for i in get("/api/review-inbox").json()] == [frame_label["id"]]  # accepted: gone

    # annotators label but do not review: no inbox, no link; regulators read, and every write is refused
    annotator_page = api.get(f"/media/{image_id}", headers={"accept": "text/html"} | bearer("annotator")).text
    assert 'id="nav-review"' not in annotator_page
    assert api.get("/api/review-inbox", **as_("annotator")).status_code == 403
    assert api.get("/review", headers={"accept": "text/html"} | bearer("annotator")).status_code == 403
    assert api.get(f"/api/labels/{frame_label['id']}/diff.png", **as_("regulator")).status_code == 200
    assert api.get("/api/review-inbox", **as_("regulator")).status_code == 403
    writes = [api.post(f"/api/labels/{frame_label['id']}/review", json={"decision": "accept"}, **as_("regulator")),
              api.post(f"/api/labels/{frame_label['id']}/submit", **as_("regulator")),
              save(api, image_id, ids, f"label:{image_label['id']}", role="regulator")]
    assert [w.status_code for w in writes] == [403, 403, 403]
    assert get(f"/api/media/{image_id}/labels").json()[-1]["status"] == "accepted"  # nothing changed
