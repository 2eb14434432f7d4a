"""Correcting video frames (issues 8, 15): a sampled frame of a processed video is a media of kind ``frame``
from the moment it is sampled, corrected, saved over its parent (409 on a stale one), submitted, reviewed and
exported with the image endpoints; its export names carry the video's media id, the frame index and the time.
One media per video frame, kept unique by the database: two processes storing the same frame make one media.
In a real browser: the timeline's "Correct this frame" opens the frame in the mask editor, a stroke is saved."""

from __future__ import annotations

import io
import json
import multiprocessing
import zipfile

import cv2
import httpx
import numpy as np
import pytest
from sqlalchemy import func, select

from app import models
from app.db import make_engine, make_session_factory
from app.risk.render import encode_png
from app.services.video import runs as video_runs
from tests.web.conftest import bearer, wait_job
from tests.web.test_browser import browser, shot  # noqa: F401  (the module-scoped fixture)
from tests.web.test_labels_api import api, as_  # noqa: F401  (the fixture)
from tests.web.test_labels_browser import LABELS_SHA, _context, _drag, _hash
from tests.web.test_video_api import make_video


def processed_video(get, post, tmp_path) -> tuple[int, int, list[dict]]:
    """(flight id, video media id, frames) of a synthetic 3 s clip analysed at 4 frames/s."""
    clip = make_video(tmp_path / "moving.mp4").read_bytes()
    flight = post("/api/flights", json={"name": "frames"}).json()["id"]
    (item,) = post(f"/api/flights/{flight}/media", files=[("files", ("moving.mp4", clip, "video/mp4"))],
                   data={"video": json.dumps({"rate_fps": 4, "window": 3})}).json()
    assert wait_job(get, item["prediction"]["job"]["id"], timeout=120)["status"] == "done"
    return flight, item["id"], get(f"/api/media/{item['id']}/frames").json()


def ids_of(png: bytes) -> np.ndarray:
    return cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_UNCHANGED)


@pytest.mark.video
def test_frame_corrected_submitted_reviewed_exported(api, tmp_path):  # noqa: F811
    get = lambda path, **kw: api.get(path, **as_("analyst"), **kw)  # noqa: E731
    post = lambda path, **kw: api.post(path, **as_("analyst"), **kw)  # noqa: E731
    flight, video_id, frames = processed_video(get, post, tmp_path)
    frame = frames[3]
    assert (frame["index"], frame["t_s"]) == (6, 0.75)

    r = api.get(f"/api/media/{frame['media_id']}", **as_("annotator"))  # a media from the moment it was sampled
    assert r.status_code == 200, r.text
    fm = r.json()
    assert (fm["kind"], fm["flight_id"], fm["width"], fm["height"], fm["mime"]) == ("frame", flight, 160, 120,
                                                                                     "image/jpeg")
    assert fm["filename"] == f"moving_media{video_id}_frame000006_t0000.750s.jpg"
    assert (fm["video_media_id"], fm["frame_index"], fm["video"]) == (video_id, 6, None)
    assert fm["frame"] == {"video_media_id": video_id, "video_filename": "moving.mp4", "frame_id": frame["id"],
                           "prediction_id": frame["prediction_id"], "position": 3, "index": 6, "t_s": 0.75}
    pred = fm["prediction"]
    assert pred["status"] == "done" and pred["model_name"] and fm["risk"]["max_level"] is not None
    assert pred["id"] == frame["frame_prediction_id"] and (fm["prev_id"], fm["next_id"]) == (None, None)
    assert api.post(f"/api/frames/{frame['id']}/correction", **as_("annotator")).status_code == 404  # it went
    assert api.post(f"/api/media/{fm['id']}/labels", data={"parent": f"prediction:{pred['id']}"},
                    files={"mask": ("m.png", b"x", "image/png")}, **as_("regulator")).status_code == 403

    # the frame media is no upload: the gallery and the flight's count list the video only
    assert [m["id"] for m in get(f"/api/flights/{flight}/media").json()] == [video_id]
    assert get(f"/api/flights/{flight}").json()["media_count"] == 1
    # the image endpoints serve the frame: its prediction is the frame's mask, its image the frame's JPEG
    predicted = ids_of(get(f"/api/media/{fm['id']}/data/classes.png").content)
    assert predicted.shape == (120, 160)
    assert get(f"/api/media/{fm['id']}/superpixels.png").status_code == 200
    page = api.get(f"/media/{fm['id']}", headers={"accept": "text/html"} | bearer("annotator")).text
    assert "t = 0.75 s" in page and f'href="/media/{video_id}?t=0.75"' in page and 'id="edit-toggle"' in page

    # versions with lineage and the 409 of a stale parent, as for an image
    ids = predicted.copy()
    ids[20:60, 30:90] = 15
    save = lambda mask, parent, role: api.post(  # noqa: E731
        f"/api/media/{fm['id']}/labels", data={"parent": parent},
        files={"mask": ("mask.png", encode_png(mask), "image/png")}, **as_(role))
    r = save(ids, f"prediction:{pred['id']}", "annotator")
    assert r.status_code == 201, r.text
    v1 = r.json()
    assert (v1["version"], v1["prediction_id"], v1["author"]) == (1, pred["id"], "annotator")
    assert v1["changed_share"] == pytest.approx(np.count_nonzero(ids != predicted) / ids.size)
    stale = save(ids, f"prediction:{pred['id']}", "analyst")
    assert stale.status_code == 409 and stale.json()["latest"]["id"] == v1["id"]
    ids[0:10, :] = 9
    v2 = save(ids, f"label:{v1['id']}", "annotator").json()
    assert v2["parent_label_id"] == v1["id"] and v2["version"] == 2

    assert api.post(f"/api/labels/{v2['id']}/submit", **as_("annotator")).json()["status"] == "submitted"
    assert api.post(f"/api/labels/{v2['id']}/review", json={"decision": "accept", "comment": "ok"},
                    **as_("annotator")).status_code == 403  # annotators do not review
    r = api.post(f"/api/labels/{v2['id']}/review", json={"decision": "accept", "comment": "frame ok"},
                 **as_("analyst"))
    assert r.status_code == 200 and r.json()["status"] == "accepted", r.text
    tl = get(f"/api/media/{video_id}/timeline.json").json()
    assert tl["corrections"] == [{"position": 3, "detached": False, "media_id": fm["id"], "index": 6, "t_s": 0.75,
                                  "filename": fm["filename"], "label_version": 2, "label_status": "accepted"}]

    # the export holds the frame, named by media ids, frame index and time; deterministic
    one = get(f"/api/exports/labels.zip?flight={flight}").content
    assert api.get(f"/api/exports/labels.zip?flight={flight}", **as_("admin")).content == one
    zf = zipfile.ZipFile(io.BytesIO(one))
    stem = f"{fm['id']:06d}_moving_media{video_id}_frame000006_t0000.750s"
    assert {f"images/{stem}.jpg", f"labels/{stem}.png"} <= set(zf.namelist())
    assert np.array_equal(ids_of(zf.read(f"labels/{stem}.png")), ids)
    assert zf.read(f"images/{stem}.jpg") == get(f"/api/media/{fm['id']}/image").content
    (item,) = json.loads(zf.read("manifest.json"))["items"]
    assert (item["media_id"], item["label_id"], item["frame"]["t_s"], item["frame"]["index"]) == (fm["id"], v2["id"],
                                                                                                   0.75, 6)
    assert item["model"]["prediction_id"] == pred["id"]
    assert item["frame"] == fm["frame"]

    # the flight's evidence report lists the video as its input and the frame's correction and review
    report = get(f"/api/flights/{flight}/report.json").json()
    assert [m["id"] for m in report["media"]] == [video_id]
    assert {(c["media_id"], c["label_version"]) for c in report["corrections"]} == {(fm["id"], 1), (fm["id"], 2)}
    assert [(r["media_id"], r["status"], r["filename"]) for r in report["reviews"]] == [
        (fm["id"], "accepted", "moving.mp4 @ 00:00.75")]  # named by its video and time (issue 38)


@pytest.mark.video
def test_reprocessing_keeps_frame_corrections(api, tmp_path):  # noqa: F811
    """A correction belongs to its video frame: a run that samples the frame again shows it at its new place
    (the same media and labels), a run that does not lists it detached; it is never lost."""
    get = lambda path, **kw: api.get(path, **as_("analyst"), **kw)  # noqa: E731
    post = lambda path, **kw: api.post(path, **as_("analyst"), **kw)  # noqa: E731
    _, video_id, frames = processed_video(get, post, tmp_path)
    fm = get(f"/api/media/{frames[3]['media_id']}").json()  # video frame 6 at 0.75 s
    mask = ids_of(get(f"/api/media/{fm['id']}/data/classes.png").content)
    mask[:20] = 15
    r = api.post(f"/api/media/{fm['id']}/labels", data={"parent": f"prediction:{fm['prediction']['id']}"},
                 files={"mask": ("mask.png", encode_png(mask), "image/png")}, **as_("annotator"))
    assert r.status_code == 201, r.text

    def reprocess(options: dict) -> dict:
        r = post(f"/api/media/{video_id}/process", json=options)
        assert r.status_code == 202, r.text
        assert wait_job(get, r.json()["id"], timeout=120)["status"] == "done"
        return get(f"/api/media/{video_id}/timeline.json").json()

    tl = reprocess({"rate_fps": 2, "window": 0})  # frames 0, 4, 8, ...: frame 6 is not sampled
    assert 6 not in [f["index"] for f in tl["frames"]]
    (c,) = tl["corrections"]
    assert (c["media_id"], c["position"], c["detached"], c["label_version"]) == (fm["id"], None, True, 1)

    tl = reprocess({"rate_fps": 8, "start_s": 0.5, "window": 0})  # frames 4, 5, 6, ...: frame 6 is third
    (c,) = tl["corrections"]
    assert (c["media_id"], c["position"], c["detached"]) == (fm["id"], 2, False)
    assert tl["frames"][2]["index"] == 6
    assert tl["frames"][2]["media_id"] == fm["id"]  # the new run's frame 6 is the same media, with its label
    again = get(f"/api/media/{fm['id']}").json()
    assert again["prediction"]["id"] == tl["frames"][2]["frame_prediction_id"] != fm["prediction"]["id"]
    (label,) = get(f"/api/media/{fm['id']}/labels").json()
    assert np.array_equal(ids_of(get(f"/api/labels/{label['id']}.png").content), mask)

    # deleting the video deletes its frames' media (every run's), with their labels
    sampled = {f["media_id"] for f in frames} | {f["media_id"] for f in tl["frames"]}
    gone = api.delete(f"/api/media/{video_id}", **as_("analyst")).json()
    assert set(gone["media_ids"]) == {video_id} | sampled and gone["labels"] == 1
    assert all(get(f"/api/media/{m}").status_code == 404 for m in sampled)


@pytest.mark.video
def test_correct_a_frame_from_the_timeline(browser, live_server, tmp_path):  # noqa: F811
    with httpx.Client(base_url=live_server.url, timeout=60, headers=bearer("analyst")) as http:
        _, video_id, frames = processed_video(http.get, http.post, tmp_path)
    context, page, problems = _context(browser, live_server, "annotator")
    page.goto(f"/media/{video_id}?t=1.0")  # the timeline starts at the frame nearest 1 s
    page.wait_for_selector("#timeline-app[data-ready=true]", timeout=30_000)
    assert page.get_attribute("#timeline-app", "data-position") == "4"
    page.focus("#viewport")
    page.keyboard.press("ArrowRight")
    page.wait_for_function("() => document.getElementById('timeline-app').dataset.position === '5'")
    frame = frames[5]
    page.keyboard.press("e")  # "Correct this frame": the viewer's mask editor on the frame, editing
    page.wait_for_selector("#viewer-app[data-editor-ready=true]", timeout=60_000)
    assert page.url.endswith("#edit")
    assert f"t = {frame['t_s']:.2f} s" in page.inner_text("#frame-info")
    back = page.get_attribute("#back-to-timeline", "href")
    assert back == f"/media/{video_id}?t={frame['t_s']}"
    media_id = int(page.get_attribute("#viewer-app", "data-media-id"))

    page.keyboard.press("1")  # class 15 (person)
    page.keyboard.press("5")
    _drag(page, [(300, 300), (700, 420)])
    assert int(page.get_attribute("#viewer-app", "data-edited")) > 0
    expected = page.evaluate(LABELS_SHA)
    shot(page, "frame_editor.png")
    page.click("#save")
    page.wait_for_selector("#editor-msg .ok:has-text('saved v1')")
    page.click(".label-version .submit")
    page.wait_for_selector(".label-version .badge.submitted")

    page.click("#back-to-timeline")  # back at the same frame, which now shows its correction
    page.wait_for_selector("#timeline-app[data-ready=true]", timeout=30_000)
    assert page.get_attribute("#timeline-app", "data-position") == "5"
    assert "correction v1 submitted" in page.inner_text("#frame-label")
    shot(page, "frame_timeline.png")
    context.close()
    assert not problems, problems

    with httpx.Client(base_url=live_server.url, headers=bearer("analyst")) as http:
        media = http.get(f"/api/media/{media_id}").json()
        (label,) = http.get(f"/api/media/{media_id}/labels").json()
        ids = ids_of(http.get(f"/api/labels/{label['id']}.png").content)
    assert (media["kind"], media["id"], media["frame"]["frame_id"]) == ("frame", frame["media_id"], frame["id"])
    assert (label["author"], label["status"], label["prediction_id"]) == ("annotator", "submitted",
                                                                          media["prediction"]["id"])
    assert _hash(ids) == expected and np.count_nonzero(ids == 15) > 0


def _store_frames(url: str, video_id: int, indices: list[int], start, out) -> None:
    """One process of the race below: the frame media of each index, each in its own transaction."""
    engine = make_engine(url)
    with make_session_factory(engine)() as session:
        row = session.get(models.Media, video_id)
        start.wait()
        ids = []
        for index in indices:
            ids.append(video_runs.frame_media(session, row, index, index / 8, "ab" * 32, 1, 160, 120, []).id)
            session.commit()
    engine.dispose()
    out.put(ids)


def test_two_processes_storing_the_same_frames_make_one_media_each(settings):
    """Two OS processes (separate connections to the same database file) get-or-create the media of the same
    video frames at once: the unique pair in the database makes one media per frame, and both get its id."""
    url = settings.database_url
    engine = make_engine(url)
    with make_session_factory(engine)() as session:
        flight = models.Flight(name="race")
        clip = models.Media(flight=flight, kind="video", filename="race.mp4", mime="video/mp4", width=160,
                            height=120, size_bytes=1, sha256="cd" * 32, video={"fps": 8.0})
        session.add(clip)
        session.commit()
        video_id = clip.id
    indices = list(range(40))
    ctx = multiprocessing.get_context("spawn")
    start, out = ctx.Barrier(2), ctx.Queue()
    procs = [ctx.Process(target=_store_frames, args=(url, video_id, indices, start, out)) for _ in range(2)]
    for proc in procs:
        proc.start()
    results = [out.get(timeout=120) for _ in procs]
    for proc in procs:
        proc.join(timeout=60)
        assert proc.exitcode == 0
    assert results[0] == results[1] and len(set(results[0])) == len(indices)
    with make_session_factory(engine)() as session:
        rows = session.scalars(select(models.Media).where(models.Media.video_media_id == video_id)).all()
        assert sorted(m.frame_index for m in rows) == indices and {m.kind for m in rows} == {"frame"}
        assert rows[6].filename == f"race_media{video_id}_frame000006_t0000.750s.jpg"
        assert session.scalar(select(func.count()).select_from(models.Media)
                              .where(models.Media.flight_id == rows[0].flight_id)) == len(indices) + 1
    engine.dispose()
