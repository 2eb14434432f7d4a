"""Issue 35 (3): the pixel limit holds for every decoded frame of a video, not only its header and frame 0. An MKV
whose frame 0 is 64x64 and whose later MJPEG frames are over the limit (muxed as packets: an encoder keeps one
size) passes the upload's probe, and its analysis fails at the first large frame, before converting it (none of
the large frames is stored); a stream whose frame size changes within the limit is refused as well. And (LOW)
timeline.json names no server path."""

from __future__ import annotations

import io
import json
from dataclasses import replace
from fractions import Fraction

import av
import numpy as np
import pytest
from fastapi.testclient import TestClient
from PIL import Image
from sqlalchemy import text

from app.main import create_app
from app.video.probe import VideoError, probe_video
from app.video.sampling import iter_frames
from tests.web.conftest import connect, login, wait_job

LIMIT = 1_000_000


def mjpeg_mkv(sizes: list[tuple[int, int]], fps: int = 4) -> bytes:
    """An MKV of one MJPEG frame per (width, height) in ``sizes``."""
    buf = io.BytesIO()
    with av.open(buf, "w", format="matroska") as out:
        stream = out.add_stream("mjpeg", rate=fps)
        stream.width, stream.height = sizes[0]
        stream.pix_fmt = "yuvj420p"
        for i, (w, h) in enumerate(sizes):
            jpeg = io.BytesIO()
            Image.fromarray(np.full((h, w, 3), 60 + 10 * i, np.uint8)).save(jpeg, "JPEG", quality=50)
            packet = av.Packet(jpeg.getvalue())
            packet.stream, packet.time_base = stream, Fraction(1, fps)
            packet.pts = packet.dts = i
            packet.is_keyframe = True
            out.mux(packet)
    return buf.getvalue()


def test_every_decoded_frame_is_checked(tmp_path):
    path = tmp_path / "grows.mkv"
    path.write_bytes(mjpeg_mkv([(64, 64)] + [(2000, 2000)] * 3))
    info = probe_video(path, max_pixels=LIMIT)  # header and frame 0: 64x64
    assert (info.width, info.height, info.frame_count) == (64, 64, 4)
    frames = iter_frames(path, [0, 1, 2, 3], max_pixels=LIMIT)
    assert next(frames)[2].shape == (64, 64, 3)
    with pytest.raises(VideoError, match=r"grows.mkv: frame 1: frames of 2000x2000 have 4,000,000 pixels"):
        next(frames)
    path.write_bytes(mjpeg_mkv([(64, 64), (64, 64), (128, 96)]))
    with pytest.raises(VideoError, match="frame 2 is 128x96, the frames before it 64x64"):
        list(iter_frames(path, [0, 1, 2], max_pixels=LIMIT))


def test_a_video_growing_past_the_limit_fails_its_job_with_no_large_frame_stored(settings):
    with TestClient(create_app(replace(settings, max_pixels=LIMIT))) as c:
        login(c)
        flight = c.post("/api/flights", json={"name": "bomb"}).json()["id"]
        data = mjpeg_mkv([(64, 64)] + [(1500, 1500)] * 7)
        r = c.post(f"/api/flights/{flight}/media", files=[("files", ("grows.mkv", data, "video/x-matroska"))],
                   data={"video": '{"rate_fps": null}'})
        assert r.status_code == 200, r.text
        (item,) = r.json()
        job = wait_job(c.get, item["prediction"]["job"]["id"])
        assert job["status"] == "failed" and "frame 1: frames of 1500x1500" in job["error"], job
        frames = c.get(f"/api/media/{item['id']}/frames").json()
        assert [f["index"] for f in frames] == [0]  # frame 0 (64x64) was analysed; none of the large ones


def test_timeline_json_shows_no_server_path_even_for_an_old_run(settings):
    """Issue 35 LOW: a run's summary no longer names the video's absolute path, and one stored by an older
    version (``summary.video.path``) is shown without it."""
    with TestClient(create_app(settings)) as c:
        login(c)
        flight = c.post("/api/flights", json={"name": "paths"}).json()["id"]
        (item,) = c.post(f"/api/flights/{flight}/media", data={"video": '{"rate_fps": null}'},
                         files=[("files", ("even.mkv", mjpeg_mkv([(64, 64)] * 4), "video/x-matroska"))]).json()
        assert wait_job(c.get, item["prediction"]["job"]["id"])["status"] == "done"
        assert str(settings.data_dir) not in json.dumps(c.get(f"/api/media/{item['id']}/timeline.json").json())
        with connect(settings) as conn:  # what a run of an older version stored
            conn.execute(text("UPDATE video_run SET summary = :s"),
                         {"s": json.dumps({"video": {"path": str(settings.data_dir / "x.mkv"), "fps": 4.0}})})
            conn.commit()
        summary = c.get(f"/api/media/{item['id']}/timeline.json").json()["summary"]
        assert summary == {"video": {"fps": 4.0}}
