"""Issue 35 (6): an upload is decoded once. A progressive JPEG (a decode pass per scan) leaves its pixels in the
store's working copy at upload, and inference, the full-size overlay, superpixels and GrabCut read that copy,
never the original again: with the original's bytes spoilt after upload, all of them still work, through a
real server, the real tiny model and a real SQLite file. A baseline JPEG is its own working copy."""

from __future__ import annotations

import cv2
import numpy as np

from app.imaging import decode_image
from app.storage import Storage
from tests.web.conftest import encode, variant, wait_job
from tests.web.test_assist_api import BOX, disc_scene


def _upload(http, flight: int, name: str, data: bytes) -> dict:
    (item,) = http.post(f"/api/flights/{flight}/media", files=[("files", (name, data, "image/jpeg"))]).json()
    assert wait_job(http.get, item["prediction"]["job"]["id"], timeout=120)["status"] == "done"
    return http.get(f"/api/media/{item['id']}").json()


def test_a_progressive_upload_is_read_from_its_working_copy_only(http, settings):
    storage = Storage(settings.files_dir)
    flight = http.post("/api/flights", json={"name": "decode once"}).json()["id"]
    rgb, _ = disc_scene()
    progressive = encode(rgb, "JPEG", quality=92, progressive=True)
    assert progressive.count(b"\xff\xda") > 1  # several scans
    media = _upload(http, flight, "progressive.jpg", progressive)
    work = storage.path("work", media["sha256"])
    assert work.is_file() and np.array_equal(decode_image(work.read_bytes()), decode_image(progressive))

    baseline = _upload(http, flight, "baseline.jpg", encode(variant(rgb, 1), "JPEG", quality=92))
    assert not storage.path("work", baseline["sha256"]).exists()  # decoded in one pass: its own working copy

    storage.path("image", media["sha256"], ".jpg").write_bytes(b"\xff\xd8 spoilt after upload")
    job = http.post(f"/api/media/{media['id']}/process")
    assert job.status_code == 202, job.text
    assert wait_job(http.get, job.json()["id"], timeout=120)["status"] == "done"  # inference read the copy
    overlay = http.get(f"/api/media/{media['id']}/layers/overlay.png")  # full size: the image under the risk
    assert overlay.status_code == 200, overlay.text
    shown = cv2.imdecode(np.frombuffer(overlay.content, np.uint8), cv2.IMREAD_COLOR)
    assert shown.shape[:2] == rgb.shape[:2]
    assert http.get(f"/api/media/{media['id']}/superpixels.png").status_code == 200
    cut = http.post(f"/api/media/{media['id']}/assist/grabcut", json={"box": BOX})
    assert cut.status_code == 200 and int(cut.headers["X-Assist-Pixels"]) > 0, cut.text
