"""Carrying a video frame's correction to its neighbouring sampled frames (issue 17): the label is warped by the
homography between the frames (the risk memory's registration) and saved as a draft on each neighbour that
aligns well enough; a neighbour that does not align (a noise frame) or that holds someone's work (a submitted
label, another user's draft, the annotator's own hand-made draft) is skipped with the reason. On the synthetic
clip the texture pans 2 px right and 1 px down per video frame, so the carried label must match the source
label shifted by that much. In a real browser: the timeline's carry button and its per-neighbour result."""

from __future__ import annotations

import json

import cv2
import httpx
import numpy as np
import pytest

from app.risk.render import encode_png
from app.risk.taxonomy import IGNORE_INDEX
from tests.web.conftest import bearer, wait_job
from tests.web.test_browser import browser, shot  # noqa: F401  (the module-scoped fixture)
from tests.web.test_frame_corrections import ids_of, processed_video
from tests.web.test_labels_api import api, as_, upload  # noqa: F401  (the fixture)
from tests.web.test_labels_browser import _context
from tests.web.test_video_api import H, W, make_video

pytestmark = pytest.mark.video

NOISE_INDEX = 12  # the video frame replaced by noise (sampled position 6 at 4 frames/s of an 8 frames/s clip)
SOURCE = 5  # the corrected sampled position: video frame 10


def clip_with_noise_frame(path) -> bytes:
    """make_video's panning clip with video frame NOISE_INDEX replaced by noise (nothing to align it by)."""
    src = make_video(path.with_name("plain.mp4"))
    cap = cv2.VideoCapture(str(src))
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), cap.get(cv2.CAP_PROP_FPS), (W, H))
    rng = np.random.default_rng(7)
    k = 0
    while (got := cap.read())[0]:
        vw.write(rng.integers(0, 256, (H, W, 3), dtype=np.uint8) if k == NOISE_INDEX else got[1])
        k += 1
    vw.release()
    return path.read_bytes()


def source_label() -> np.ndarray:
    """A hand correction: class 2 everywhere, a person-class (15) block, an unlabelled (255) band on top."""
    ids = np.full((H, W), 2, np.uint8)
    ids[30:90, 40:120] = 15
    ids[:8] = IGNORE_INDEX
    return ids


def shifted(ids: np.ndarray, frames: int) -> np.ndarray:
    """``ids`` as seen ``frames`` video frames later: the scene moves 2 px left and 1 px up per frame."""
    out = np.full_like(ids, IGNORE_INDEX)
    dx, dy = 2 * frames, frames
    ys, xs = np.mgrid[0:H, 0:W]
    sy, sx = ys + dy, xs + dx
    inside = (sy >= 0) & (sy < H) & (sx >= 0) & (sx < W)
    out[inside] = ids[sy[inside], sx[inside]]
    return out


def iou(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.count_nonzero(a & b)) / max(1, np.count_nonzero(a | b))


def save(api, media_id, ids, parent, role):  # noqa: F811
    r = api.post(f"/api/media/{media_id}/labels", data={"parent": parent},
                 files={"mask": ("mask.png", encode_png(ids), "image/png")}, **as_(role))
    assert r.status_code == 201, r.text
    return r.json()


def test_correction_carried_to_aligned_neighbours_only(api, tmp_path):  # noqa: F811
    get = lambda path, **kw: api.get(path, **as_("analyst"), **kw)  # noqa: E731
    post = lambda path, **kw: api.post(path, **as_("analyst"), **kw)  # noqa: E731
    flight = post("/api/flights", json={"name": "carry"}).json()["id"]
    (item,) = post(f"/api/flights/{flight}/media", data={"video": json.dumps({"rate_fps": 4, "window": 3})},
                   files=[("files", ("noisy.mp4", clip_with_noise_frame(tmp_path / "noisy.mp4"), "video/mp4"))]).json()
    assert wait_job(get, item["prediction"]["job"]["id"], timeout=120)["status"] == "done"
    video_id, frames = item["id"], get(f"/api/media/{item['id']}/frames").json()
    assert [f["index"] for f in frames[3:8]] == [6, 8, 10, 12, 14]
    opened = {p: api.get(f"/api/media/{frames[p]['media_id']}", **as_("annotator")).json() for p in (SOURCE, 4)}
    src = opened[SOURCE]
    label = source_label()
    v1 = save(api, src["id"], label, f"prediction:{src['prediction']['id']}", "annotator")
    mine = ids_of(get(f"/api/media/{opened[4]['id']}/data/classes.png").content).copy()
    mine[0, 0] = 255  # a version changes a pixel at least (issue 38)
    theirs = save(api, opened[4]["id"], mine, f"prediction:{opened[4]['prediction']['id']}",
                  "analyst")  # another user's draft on frame 8

    r = api.post(f"/api/media/{src['id']}/propagate", json={"span": 2}, **as_("annotator"))
    assert r.status_code == 200, r.text
    res = r.json()
    assert res["source"] == {"media_id": src["id"], "label_id": v1["id"], "version": 1, "index": 10, "t_s": 1.25,
                             "position": SOURCE}
    assert res["min_inliers"] == 30
    by_index = {n["index"]: n for n in res["neighbours"]}
    assert list(by_index) == [6, 8, 12, 14]
    assert [by_index[i]["status"] for i in (6, 8, 12, 14)] == ["saved", "skipped", "skipped", "saved"]
    assert by_index[8]["reason"] == "already labelled: v1 is analyst's draft"
    assert by_index[8]["media_id"] == opened[4]["id"]
    assert by_index[12]["reason"].startswith("poor alignment:") and by_index[12]["inliers"] < 30, by_index[12]
    assert by_index[12]["media_id"] == frames[6]["media_id"]  # the frame's media, left without a label
    assert get(f"/api/media/{frames[6]['media_id']}/labels").json() == []

    for index in (6, 14):
        n = by_index[index]
        assert n["inliers"] >= 30 and n["label_version"] == 1
        media = get(f"/api/media/{n['media_id']}").json()
        assert (media["kind"], media["frame_index"]) == ("frame", index)
        (lab,) = get(f"/api/media/{n['media_id']}/labels").json()
        assert (lab["id"], lab["status"], lab["author"], lab["parent_label_id"], lab["prediction_id"]) == (
            n["label_id"], "draft", "annotator", None, media["prediction"]["id"])
        carried = ids_of(get(f"/api/labels/{lab['id']}.png").content)
        expected = shifted(label, index - 10)
        assert iou(carried == 15, expected == 15) > 0.9, iou(carried == 15, expected == 15)
        both = (carried != IGNORE_INDEX) & (expected != IGNORE_INDEX)
        assert np.mean(carried[both] == expected[both]) > 0.95
        assert iou(carried != IGNORE_INDEX, expected != IGNORE_INDEX) > 0.9  # 255 where the source does not reach
    assert (ids_of(get(f"/api/labels/{by_index[14]['label_id']}.png").content)[:, -4:] == IGNORE_INDEX).all()
    assert np.array_equal(ids_of(get(f"/api/labels/{theirs['id']}.png").content), mine)  # untouched

    # the timeline marks the carried drafts; the audit trail has each carry with its source and alignment
    tl = {c["index"]: c for c in get(f"/api/media/{video_id}/timeline.json").json()["corrections"]}
    assert set(tl) == {6, 8, 10, 14}
    for index in (6, 14):
        note = tl[index]["propagated_from"]
        assert (tl[index]["label_status"], note["from_media_id"], note["from_label_id"], note["from_t_s"],
                note["by"]) == ("draft", src["id"], v1["id"], 1.25, "annotator")
    assert "propagated_from" not in tl[8] and "propagated_from" not in tl[10]
    events = api.get("/api/audit?object_type=media", **as_("admin")).json()
    carries = [e for e in events if e["action"] == "label.propagate"]
    assert sorted(int(e["object_id"]) for e in carries) == sorted(by_index[i]["media_id"] for i in (6, 14))
    assert all(e["actor"] == "annotator" and e["before"] == f"label {v1['id']} of media {src['id']}" for e in carries)

    # the annotator submits the carried draft of frame 6 and edits the source: a second carry leaves frame 6
    # alone (submitted) and re-carries frame 14 (its untouched carried draft) as v2 over v1
    assert api.post(f"/api/labels/{by_index[6]['label_id']}/submit", **as_("annotator")).status_code == 200
    label2 = label.copy()
    label2[95:115, 20:60] = 9
    v2 = save(api, src["id"], label2, f"label:{v1['id']}", "annotator")
    again = {n["index"]: n for n in api.post(f"/api/media/{src['id']}/propagate", json={"span": 2},
                                             **as_("annotator")).json()["neighbours"]}
    assert again[6]["status"] == "skipped" and again[6]["reason"] == "already labelled: v1 is submitted"
    assert (again[14]["status"], again[14]["label_version"]) == ("saved", 2)
    v14 = get(f"/api/media/{again[14]['media_id']}/labels").json()
    assert v14[1]["parent_label_id"] == v14[0]["id"]
    carried = ids_of(get(f"/api/labels/{v14[1]['id']}.png").content)
    assert iou(carried == 9, shifted(label2, 4) == 9) > 0.8  # the small new block, carried too
    tl = {c["index"]: c for c in get(f"/api/media/{video_id}/timeline.json").json()["corrections"]}
    assert tl[14]["propagated_from"]["from_label_id"] == v2["id"] and tl[14]["label_version"] == 2

    # once the annotator edits the carried draft by hand, it is their own work: never carried over again
    edited = carried.copy()
    edited[0, 0] = 15 if edited[0, 0] != 15 else 3  # a hand edit changes a pixel at least (issue 38)
    save(api, again[14]["media_id"], edited, f"label:{v14[1]['id']}", "annotator")
    third = {n["index"]: n for n in api.post(f"/api/media/{src['id']}/propagate", json={"span": 2},
                                             **as_("annotator")).json()["neighbours"]}
    assert third[14]["reason"] == "already labelled: v3 is your own draft"
    assert [n["status"] for n in third.values()] == ["skipped"] * 4
    tl = {c["index"]: c for c in get(f"/api/media/{video_id}/timeline.json").json()["corrections"]}
    assert "propagated_from" not in tl[14]


def test_propagate_refusals(api, tmp_path):  # noqa: F811
    get = lambda path, **kw: api.get(path, **as_("analyst"), **kw)  # noqa: E731
    post = lambda path, **kw: api.post(path, **as_("analyst"), **kw)  # noqa: E731
    _, video_id, frames = processed_video(get, post, tmp_path)
    fm = get(f"/api/media/{frames[0]['media_id']}").json()
    url = f"/api/media/{fm['id']}/propagate"

    r = api.post(url, json={}, **as_("annotator"))
    assert r.status_code == 409 and "no label to carry" in r.json()["detail"]
    save(api, fm["id"], source_label(), f"prediction:{fm['prediction']['id']}", "annotator")
    assert api.post(url, json={"span": 1}, **as_("regulator")).status_code == 403
    assert api.post(url, json={"span": 0}, **as_("annotator")).status_code == 422
    assert api.post(url, json={"span": 9}, **as_("annotator")).status_code == 422
    r = api.post(f"/api/media/{video_id}/propagate", json={}, **as_("annotator"))
    assert r.status_code == 422 and "is a video, not a video frame" in r.json()["detail"]
    _, image_id, _ = upload(api)
    r = api.post(f"/api/media/{image_id}/propagate", json={}, **as_("annotator"))
    assert r.status_code == 422 and "is an image, not a video frame" in r.json()["detail"]
    assert api.post("/api/media/99999/propagate", json={}, **as_("annotator")).status_code == 404

    # the first frame has neighbours on one side only; no body means span 2
    r = api.post(url, **as_("annotator"))
    assert r.status_code == 200, r.text
    assert [(n["index"], n["status"]) for n in r.json()["neighbours"]] == [(2, "saved"), (4, "saved")]

    api.app.state.groundrisk.worker.stop()  # the reprocess stays queued: the video's run is active
    assert post(f"/api/media/{video_id}/process", json={"rate_fps": 4}).status_code == 202
    r = api.post(url, json={}, **as_("annotator"))
    assert r.status_code == 409 and "is queued" in r.json()["detail"]


def test_carry_from_the_timeline(browser, live_server, tmp_path):  # noqa: F811
    with httpx.Client(base_url=live_server.url, timeout=60, headers=bearer("analyst")) as http:
        _, video_id, frames = processed_video(http.get, http.post, tmp_path)
        fm = http.get(f"/api/media/{frames[4]['media_id']}").json()
    context, page, problems = _context(browser, live_server, "regulator")
    page.goto(f"/media/{video_id}?t=1.0")
    page.wait_for_selector("#timeline-app[data-ready=true]", timeout=30_000)
    assert page.query_selector("#propagate-frame") is None  # not for a read-only role
    context.close()

    context, page, problems2 = _context(browser, live_server, "annotator")
    page.goto(f"/media/{video_id}?t=1.0")
    page.wait_for_selector("#timeline-app[data-ready=true]", timeout=30_000)
    assert page.is_hidden("#propagate-controls")  # the frame has no label yet
    with httpx.Client(base_url=live_server.url, timeout=60, headers=bearer("annotator")) as http:
        r = http.post(f"/api/media/{fm['id']}/labels", data={"parent": f"prediction:{fm['prediction']['id']}"},
                      files={"mask": ("mask.png", encode_png(source_label()), "image/png")})
        assert r.status_code == 201, r.text
    page.reload()
    page.wait_for_selector("#timeline-app[data-ready=true]", timeout=30_000)
    assert page.get_attribute("#timeline-app", "data-position") == "4"
    page.fill("#propagate-span", "1")
    page.click("#propagate-frame")
    page.wait_for_selector("#propagate-list li[data-status=saved]")
    items = page.query_selector_all("#propagate-list li")
    assert [i.get_attribute("data-index") for i in items] == ["6", "10"]
    assert all(i.get_attribute("data-status") == "saved" for i in items), [i.inner_text() for i in items]
    assert "draft v1 saved" in items[0].inner_text()
    page.wait_for_selector("#corrections li[data-propagated=true]")
    carried = page.query_selector_all("#corrections li[data-propagated=true]")
    assert len(carried) == 2 and "carried from t = 1.00 s" in carried[0].inner_text()
    shot(page, "frame_propagate.png")
    page.focus("#viewport")
    page.keyboard.press("ArrowRight")  # the next frame shows its carried draft
    page.wait_for_function("() => document.getElementById('timeline-app').dataset.position === '5'")
    assert "correction v1 draft · carried from t = 1.00 s" in page.inner_text("#frame-label")
    context.close()
    assert not problems and not problems2, (problems, problems2)
