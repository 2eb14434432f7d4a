"""Video through the web API: upload (probe, refuse corrupt files), background analysis with progress, frames,
timeline, annotated H.264 and shares, reprocess with other options, cancel, resume after a restart."""

from __future__ import annotations

import csv
import io
import json
import time
from dataclasses import replace
from pathlib import Path

import av
import cv2
import numpy as np
import pytest
from fastapi.testclient import TestClient
from PIL import Image
from sqlalchemy import select

from app import models
from app.jobs.worker import Worker
from app.main import create_app
from app.risk.decision import default_rule, effective_levels
from app.services import jobs
from app.services.job_kinds import Runtime
from app.services.video import execution as video_execution
from app.storage import Storage
from tests.conftest import SHARED, need_shared, texture
from tests.web.conftest import encode, login, make_settings, synthetic_rgb, wait_job

pytestmark = pytest.mark.video

W, H, FPS = 160, 120, 8
SAMPLE = SHARED / "data" / "video" / "nadir_junction.mp4"



def make_video(path: Path, frames: int = 24) -> Path:
    """A panning texture with a bright square and a red disc moving across it (MPEG-4 via OpenCV)."""
    world = texture(W + 2 * frames + 8, H + frames + 8)
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), FPS, (W, H))
    assert vw.isOpened()
    for k in range(frames):
        g = world[k : k + H, 2 * k : 2 * k + W]
        rgb = np.stack([g, (g * 0.8).astype(np.uint8), (g * 0.6).astype(np.uint8)], axis=2).copy()
        rgb[50:66, 10 + 4 * k : 26 + 4 * k] = 250
        cv2.circle(rgb, (140 - 3 * k, 30), 7, (230, 40, 40), -1)
        vw.write(cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    vw.release()
    return path


@pytest.fixture(scope="module")
def clip(tmp_path_factory) -> bytes:
    return make_video(tmp_path_factory.mktemp("clip") / "moving.mp4").read_bytes()


@pytest.fixture
def vclient(client):
    """The app as an analyst (the conftest's cookie session + CSRF header)."""
    return client


def new_flight(c) -> int:
    r = c.post("/api/flights", json={"name": "video flight"})
    assert r.status_code == 201, r.text
    return r.json()["id"]


def upload(c, flight, files, options=None):
    data = {"video": json.dumps(options)} if options is not None else None
    return c.post(f"/api/flights/{flight}/media", files=[("files", f) for f in files], data=data)


def decode_count(data: bytes) -> tuple[str, int, int, int]:
    with av.open(io.BytesIO(data)) as c:
        s = c.streams.video[0]
        frames = list(c.decode(s))
        return s.codec_context.name, len(frames), frames[0].width, frames[0].height


def test_upload_analyse_frames_timeline_outputs(vclient, clip):
    c = vclient
    flight = new_flight(c)
    r = upload(c, flight, [("moving.mp4", clip, "video/mp4")], {"rate_fps": 4, "window": 3, "decay": 0.5})
    assert r.status_code == 200, r.text
    (item,) = r.json()
    assert item["kind"] == "video" and item["mime"] == "video/mp4" and (item["width"], item["height"]) == (W, H)
    v = item["video"]
    assert (v["codec"], v["fps"], v["frame_count"], v["duration_s"]) == ("mpeg4", FPS, 24, 3.0)
    job = wait_job(c.get, item["prediction"]["job"]["id"])
    assert job["status"] == "done" and job["kind"] == "video" and job["progress"] == 1.0, job

    frames = c.get(f"/api/media/{item['id']}/frames").json()
    assert [f["index"] for f in frames] == list(range(0, 24, 2))
    assert [f["t_s"] for f in frames] == [k * 0.25 for k in range(12)]
    for f in frames:
        assert sum(f["raw_shares"]) == pytest.approx(1, abs=1e-4)
        assert sum(f["remembered_shares"]) == pytest.approx(1, abs=1e-4)
        assert f["remembered_max"] >= f["raw_max"]
    tl = c.get(f"/api/media/{item['id']}/timeline.json").json()
    extra = ("level_shares", "uncertain_share", "shares_rule")  # the frames' shares under the table asked for
    assert [{k: v for k, v in f.items() if k not in extra} for f in tl["frames"]] == frames
    assert tl["run"]["status"] == "done" and tl["run"]["total_frames"] == 12
    for f, run_f in zip(tl["frames"], frames, strict=True):
        assert f["shares_rule"] == default_rule().short()  # each frame stored its probabilities
        assert sum(f["level_shares"]) + f["uncertain_share"] == pytest.approx(1, abs=1e-4)  # uncertain: in no level
        assert max(k for k, s in enumerate(f["level_shares"]) if s > 0) <= run_f["raw_max"]  # no buffers here
    default = c.get("/api/risk-tables").json()[0]
    entries = [{"class_id": e["class_id"], "level": 0} for e in default["entries"]]  # a what-if: all ideal
    flat = c.post("/api/risk-tables", json={"name": "all ideal", "note": "what-if", "entries": entries}).json()
    what_if = c.get(f"/api/media/{item['id']}/timeline.json?table={flat['id']}").json()
    assert what_if["table_id"] == flat["id"] and tl["table_id"] == default["id"]
    assert all(f["level_shares"][0] == pytest.approx(1) for f in what_if["frames"])
    assert [f["raw_shares"] for f in what_if["frames"]] == [f["raw_shares"] for f in frames]  # the run's own
    assert (tl["run"]["rate_fps"], tl["run"]["window"], tl["run"]["decay"]) == (4, 3, 0.5)
    assert tl["summary"]["done"] == 12 and tl["media"]["video"]["frame_count"] == 24
    assert set(tl["files"]) == {"annotated.mp4", "shares.csv", "shares.json"}

    mp4 = c.get(f"/api/media/{item['id']}/annotated.mp4")
    assert mp4.status_code == 200 and mp4.headers["content-type"] == "video/mp4"
    codec, n, width, _ = decode_count(mp4.content)
    assert (codec, n, width) == ("h264", 12, 2 * W)  # raw | remembered side by side
    part = c.get(f"/api/media/{item['id']}/annotated.mp4", headers={"Range": "bytes=0-99"})
    assert part.status_code == 206 and len(part.content) == 100  # seekable in a <video> element
    rows = list(csv.DictReader(c.get(f"/api/media/{item['id']}/shares.csv").text.splitlines()))
    assert [int(r["frame_index"]) for r in rows] == [f["index"] for f in frames]
    assert [float(r["raw_share_1"]) for r in rows] == pytest.approx([f["raw_shares"][1] for f in frames], abs=1e-6)
    assert len(c.get(f"/api/media/{item['id']}/shares.json").json()["frames"]) == 12

    # each sampled frame is a media (kind frame) from the start: the media endpoints serve it
    fm = frames[3]["media_id"]
    assert (frames[3]["t_s"], frames[3]["video_media_id"]) == (0.75, item["id"])
    row = c.get(f"/api/media/{fm}").json()
    assert (row["kind"], row["video_media_id"], row["frame_index"], row["filename"]) == (
        "frame", item["id"], 6, f"moving_media{item['id']}_frame000006_t0000.750s.jpg")
    assert row["frame"] == {"video_media_id": item["id"], "video_filename": "moving.mp4", "index": 6, "t_s": 0.75,
                            "prediction_id": frames[3]["prediction_id"], "frame_id": frames[3]["id"],
                            "position": 3}
    assert row["prediction"]["id"] == frames[3]["frame_prediction_id"] and row["prediction"]["status"] == "done"
    assert row["prediction"]["class_shares"] == frames[3]["class_shares"]
    img = Image.open(io.BytesIO(c.get(f"/api/media/{fm}/image").content))
    assert img.format == "JPEG" and img.size == (W, H)
    for layer in ("class", "risk", "confidence", "overlay", "remembered"):
        r = c.get(f"/api/media/{fm}/layers/{layer}.png")
        assert r.status_code == 200 and r.headers["content-type"] == "image/png", layer
        assert Image.open(io.BytesIO(r.content)).size == (W, H), layer
    for kind in ("classes", "confidence"):
        assert c.get(f"/api/media/{fm}/data/{kind}.png").status_code == 200
    assert c.get(f"/api/frames/{frames[3]['id']}/image").status_code == 404  # the frame endpoints went
    assert c.get(f"/api/media/{item['id']}/layers/remembered.png").status_code == 409  # a video is no frame
    assert Image.open(io.BytesIO(c.get(f"/api/media/{item['id']}/image?size=256").content)).size == (W, H)
    page = c.get(f"/media/{item['id']}", headers={"accept": "text/html"})
    assert page.status_code == 200 and 'id="timeline-app"' in page.text
    gallery = c.get(f"/api/flights/{flight}/media").json()
    assert gallery[0]["prediction"]["status"] == "done" and gallery[0]["risk"]["max_level"] is not None
    assert len(gallery) == 1 and c.get(f"/api/flights/{flight}").json()["media_count"] == 1  # frames: no uploads

    # reprocess: every frame of 1.0-2.0 s, no memory; the timeline follows the latest run
    r = c.post(f"/api/media/{item['id']}/process", json={"rate_fps": None, "start_s": 1.0, "end_s": 2.0, "window": 0})
    assert r.status_code == 202, r.text
    assert wait_job(c.get, r.json()["id"])["status"] == "done"
    tl2 = c.get(f"/api/media/{item['id']}/timeline.json").json()
    assert [f["index"] for f in tl2["frames"]] == list(range(8, 16))
    assert all(f["remembered_shares"] is None for f in tl2["frames"]) and tl2["run"]["window"] == 0
    again = tl2["frames"][0]  # frame 8 was sampled by the first run too: the same media, a second prediction
    assert again["media_id"] == frames[4]["media_id"]
    assert again["frame_prediction_id"] != frames[4]["frame_prediction_id"]
    assert c.get(f"/api/media/{again['media_id']}").json()["prediction"]["id"] == again["frame_prediction_id"]
    r = c.get(f"/api/media/{again['media_id']}/layers/remembered.png")  # the newest run had no memory
    assert r.status_code == 409 and "no remembered risk" in r.json()["detail"]
    assert decode_count(c.get(f"/api/media/{item['id']}/annotated.mp4").content)[1:3] == (8, W)
    bad = c.post(f"/api/media/{item['id']}/process", json={"start_s": 9.0})
    assert bad.status_code == 422 and "start_s" in bad.json()["detail"]
    assert c.post(f"/api/media/{item['id']}/process", json={"rate_fps": -1}).status_code == 422
    with c.app.state.groundrisk.session_factory() as s:
        actions = s.scalars(select(models.AuditEvent.action).where(models.AuditEvent.object_type == "media")).all()
    assert actions.count("video.process") >= 2


def test_corrupt_and_empty_videos_are_refused(vclient, settings):
    c = vclient
    flight = new_flight(c)
    noise = np.random.default_rng(0).integers(0, 256, 20000, dtype=np.uint8).tobytes()
    r = upload(c, flight, [("random.mp4", noise, "video/mp4"), ("empty.mov", b"", "video/quicktime")])
    assert r.status_code == 422, r.text
    errors = {i["filename"]: i["error"] for i in r.json()["items"]}
    assert "not a readable video" in errors["random.mp4"] and "random.mp4" in errors["random.mp4"]
    assert "empty" in errors["empty.mov"]
    assert "random.mp4" in r.json()["detail"]
    assert Storage(settings.files_dir).files() == []
    assert c.get(f"/api/flights/{flight}/media").json() == []
    r = upload(c, flight, [("bad.avi", b"RIFF" + noise[:500], "video/x-msvideo"),
                           ("ok.jpg", encode(synthetic_rgb()), "image/jpeg")])
    assert r.status_code == 207 and r.json()[0]["error"].startswith("bad.avi:") and r.json()[1]["kind"] == "image"
    assert [m["filename"] for m in c.get(f"/api/flights/{flight}/media").json()] == ["ok.jpg"]
    bad = upload(c, flight, [("x.mp4", noise, "video/mp4")], None)
    assert bad.status_code == 422
    r = c.post(f"/api/flights/{flight}/media", files=[("files", ("x.mp4", noise, "video/mp4"))],
               data={"video": "{not json"})
    assert r.status_code == 422 and "video options" in r.json()["detail"]


def test_long_video_refused_by_setting(tmp_path, template_db, tiny_model, clip):
    s = make_settings(tmp_path / "d", template_db, tiny_model)
    with TestClient(create_app(replace(s, max_video_seconds=2.0))) as c:
        login(c)
        r = upload(c, new_flight(c), [("moving.mp4", clip, "video/mp4")])
        assert r.status_code == 422 and "longer than the 2 s allowed" in r.json()["items"][0]["error"]


def test_cancel_running_and_queued(vclient, tmp_path):
    c = vclient
    long = make_video(tmp_path / "long.mp4", frames=96).read_bytes()
    flight = new_flight(c)
    (item,) = upload(c, flight, [("long.mp4", long, "video/mp4")], {"rate_fps": None}).json()
    job_id = item["prediction"]["job"]["id"]
    deadline = time.monotonic() + 60
    while c.get(f"/api/media/{item['id']}/frames").json() == []:
        assert time.monotonic() < deadline
        time.sleep(0.02)
    r = c.post(f"/api/jobs/{job_id}/cancel")
    assert r.status_code == 200 and r.json()["status"] in ("cancelling", "done"), r.text
    deadline = time.monotonic() + 60
    while (job := c.get(f"/api/jobs/{job_id}").json())["status"] == "cancelling":
        assert time.monotonic() < deadline
        time.sleep(0.05)
    assert job["status"] == "cancelled", job
    frames = c.get(f"/api/media/{item['id']}/frames").json()
    assert 0 < len(frames) < 96 and [f["position"] for f in frames] == list(range(len(frames)))
    assert c.get(f"/api/media/{item['id']}/annotated.mp4").status_code == 409
    tl = c.get(f"/api/media/{item['id']}/timeline.json").json()
    assert tl["run"]["status"] == "cancelled" and tl["files"] is None
    assert c.post(f"/api/jobs/{job_id}/cancel").status_code == 409
    # a queued job is cancelled at once (the worker is stopped so it stays queued)
    c.app.state.groundrisk.worker.stop()
    queued = c.post(f"/api/media/{item['id']}/process", json={"rate_fps": 1}).json()
    assert c.post(f"/api/media/{item['id']}/process", json={}).status_code == 409  # one active run at a time
    r = c.post(f"/api/jobs/{queued['id']}/cancel")
    assert r.status_code == 200 and r.json()["status"] == "cancelled"


class Crash(Exception):
    pass


def test_resume_after_restart(vclient, clip):
    """A run that dies after 5 frames (the process stops) is re-queued by the next worker and resumed."""
    c = vclient
    st = c.app.state.groundrisk
    st.worker.stop()  # this test drives the workers itself
    (item,) = upload(c, new_flight(c), [("moving.mp4", clip, "video/mp4")], {"rate_fps": None, "window": 2}).json()
    job_id = item["prediction"]["job"]["id"]
    with st.session_factory() as s:
        job = jobs.claim_next(s)
        assert job.id == job_id
        calls = {"n": 0}

        def stopping():
            calls["n"] += 1
            if calls["n"] > 5:
                raise Crash("power cut")
            return False

        with pytest.raises(Crash):
            video_execution.run(s, st.storage, st.model, job, st.session_factory, stopping)
    with st.session_factory() as s:
        assert s.get(models.Job, job_id).status == "running"  # as a killed process leaves it
        before = {f.position: f.id for f in s.scalars(select(models.Frame)
                                                      .where(models.Frame.video_media_id == item["id"]))}
    assert sorted(before) == [0, 1, 2, 3, 4]

    worker = Worker(Runtime(st.settings, st.session_factory, st.storage, st.model), poll_s=0.05)
    worker.start()  # re-queues the interrupted job, then runs it with resume_from=5
    try:
        job = wait_job(c.get, job_id)
    finally:
        worker.stop()
    assert job["status"] == "done" and job["attempts"] == 2, job
    frames = c.get(f"/api/media/{item['id']}/frames").json()
    assert [f["index"] for f in frames] == list(range(24))
    assert {f["position"]: f["id"] for f in frames[:5]} == before  # the first five were kept, not redone
    assert decode_count(c.get(f"/api/media/{item['id']}/annotated.mp4").content)[:2] == ("h264", 24)
    summary = c.get(f"/api/media/{item['id']}/timeline.json").json()["summary"]
    assert summary["resumed_from"] == 5 and summary["done"] == 24


def test_shared_sample_end_to_end(vclient):
    need_shared(SAMPLE)
    c = vclient
    flight = new_flight(c)
    r = upload(c, flight, [("nadir_junction.mp4", SAMPLE.read_bytes(), "video/mp4")], {"rate_fps": 2, "window": 4})
    assert r.status_code == 200, r.text
    (item,) = r.json()
    v = item["video"]
    assert (v["codec"], item["width"], item["height"], v["fps"], v["frame_count"]) == ("h264", 1920, 1080, 25.0, 177)
    assert wait_job(c.get, item["prediction"]["job"]["id"], timeout=600)["status"] == "done"
    tl = c.get(f"/api/media/{item['id']}/timeline.json").json()
    assert len(tl["frames"]) == 15 and [f["index"] for f in tl["frames"]][:3] == [0, 12, 25]
    assert sum(bool(f["aligned"]) for f in tl["frames"][1:]) >= 10
    codec, n, _, _ = decode_count(c.get(f"/api/media/{item['id']}/annotated.mp4").content)
    assert (codec, n) == ("h264", 15)
    fid = tl["frames"][5]["media_id"]
    small = c.get(f"/api/media/{fid}/layers/risk.png?size=1024")
    assert Image.open(io.BytesIO(small.content)).size == (1024, 576)


def test_video_that_lies_about_its_length_is_refused(vclient, settings, tmp_path):
    """A faststart MP4 cut short: its index still claims every frame, the data holds fewer."""
    from app.video.writer import AnnotatedVideoWriter

    path = tmp_path / "liar.mp4"
    rng = np.random.default_rng(1)
    with AnnotatedVideoWriter(path, W, H, FPS) as out:
        for _ in range(40):
            out.write(rng.integers(0, 256, (H, W, 3), dtype=np.uint8))
    data = path.read_bytes()
    flight = new_flight(vclient)
    r = upload(vclient, flight, [("liar.mp4", data[: len(data) * 6 // 10], "video/mp4")])
    assert r.status_code == 422, r.text
    (item,) = r.json()["items"]
    assert item["filename"] == "liar.mp4" and "truncated" in item["error"]
    assert Storage(settings.files_dir).files() == []
    assert vclient.get(f"/api/flights/{flight}/media").json() == []


def test_frame_risk_layers_carry_the_safety_buffers(vclient, clip):
    fid = new_flight(vclient)
    (item,) = upload(vclient, fid, [("b.mp4", clip, "video/mp4")], {"rate_fps": 4, "window": 0}).json()
    assert wait_job(vclient.get, item["prediction"]["job"]["id"])["status"] == "done"
    frame = vclient.get(f"/api/media/{item['id']}/frames").json()[0]

    def levels(query: str) -> np.ndarray:
        r = vclient.get(f"/api/media/{frame['media_id']}/data/risk.png?{query}")
        return cv2.imdecode(np.frombuffer(r.content, np.uint8), cv2.IMREAD_UNCHANGED)

    plain, buffered = levels("buffers=none&rule=raised"), levels("rule=raised")  # v2: every hazard is probable
    assert (plain >= 4).any(), "the tiny model marks some level-4/5 pixels"
    assert (buffered >= plain).all() and (buffered >= 4).sum() > (plain >= 4).sum()
    shipped = levels("")  # v3 grows buffers from probable hazards only: never more than v2
    assert (effective_levels(shipped) <= buffered).all() and (effective_levels(shipped) >= effective_levels(
        levels("buffers=none"))).all()


def test_frames_are_decided_by_the_shipped_rule_like_images(vclient, clip):
    """A video run decides its frames' levels (shares, memory, annotated video) by the shipped conservative rule
    and stores each frame's probabilities, so its layers can show either rule; ``?rule=argmax`` is the plain map."""
    from app.risk.maps import level_shares, uncertain_share

    fid = new_flight(vclient)
    (item,) = upload(vclient, fid, [("r.mp4", clip, "video/mp4")], {"rate_fps": 2, "window": 0}).json()
    assert wait_job(vclient.get, item["prediction"]["job"]["id"])["status"] == "done"
    tl = vclient.get(f"/api/media/{item['id']}/timeline.json?buffers=none").json()  # the maps below: no buffers
    assert tl["summary"]["settings"]["decision_rule"]["label"] == default_rule().label()
    frame = tl["frames"][0]

    def levels(query: str) -> np.ndarray:
        r = vclient.get(f"/api/media/{frame['media_id']}/data/risk.png?buffers=none&source=prediction&{query}")
        return cv2.imdecode(np.frombuffer(r.content, np.uint8), cv2.IMREAD_UNCHANGED)

    ruled, plain = levels(""), levels("rule=argmax")
    assert (ruled >= plain).all() and (ruled != plain).any(), "the rule raises some pixels of the tiny model"
    # the run's raw shares count uncertain pixels at the level they are treated as; the timeline's (the layer's)
    # count them apart: both from the same map
    assert level_shares(effective_levels(ruled)) == pytest.approx(frame["raw_shares"], abs=0.02)
    assert frame["level_shares"] == pytest.approx(level_shares(ruled), abs=0.02)
    assert frame["uncertain_share"] == pytest.approx(uncertain_share(ruled), abs=0.02)
    assert vclient.get(f"/api/media/{frame['media_id']}").json()["prediction"]["model_name"]  # its provenance
