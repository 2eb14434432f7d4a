"""The regulator's views (issue 38): a corrected video frame is named "video name @ mm:ss.ss", not "media 17"; the
audit hash chain is checked on demand (GET /api/audit/chain, every event). Real SQLite file, real tiny model,
real video pipeline."""

from __future__ import annotations

import json

import cv2
import numpy as np

from tests.web.conftest import bearer, wait_job
from tests.web.test_video_api import make_video


def test_a_corrected_frame_is_named_by_its_video_and_time(client, tmp_path):
    fid = client.post("/api/flights", json={"name": "frames"}).json()["id"]
    (video,) = client.post(f"/api/flights/{fid}/media", data={"video": json.dumps({"rate_fps": 2, "window": 0})},
                           files=[("files", ("junction.mp4", make_video(tmp_path / "v.mp4", 24).read_bytes(),
                                             "video/mp4"))]).json()
    assert wait_job(client.get, video["prediction"]["job"]["id"])["status"] == "done"
    frame = client.get(f"/api/media/{video['id']}/frames").json()[2]  # t = 1.0 s
    ids = cv2.imdecode(np.frombuffer(client.get(f"/api/media/{frame['media_id']}/data/classes.png").content,
                                     np.uint8), cv2.IMREAD_UNCHANGED)
    ids[:4, :4] = (ids[:4, :4] + 1) % 24  # a correction: a save identical to the prediction makes no version
    r = client.post(f"/api/media/{frame['media_id']}/labels", headers=bearer("annotator"),
                    data={"parent": f"prediction:{frame['frame_prediction_id']}"},
                    files={"mask": ("m.png", cv2.imencode(".png", ids)[1].tobytes(), "image/png")})
    assert r.status_code == 201, r.text
    page = client.get(f"/regulator/flights/{fid}", headers={"accept": "text/html"}).text
    assert "junction.mp4 @ 00:01.00" in page and f"media {frame['media_id']}<" not in page
    report = client.get(f"/api/flights/{fid}/report.json").json()
    assert [c["filename"] for c in report["corrections"]] == ["junction.mp4 @ 00:01.00"]


def test_the_hash_chain_is_checked_on_demand(client):
    client.post("/api/flights", json={"name": "an audited change"})
    r = client.get("/api/audit/chain", headers=bearer("regulator"))
    assert r.status_code == 200, r.text
    chain = r.json()
    assert chain["ok"] is True and chain["chained"] >= 1 and chain["checked_at"]
    assert client.get("/api/audit/chain", headers=bearer("annotator")).status_code == 403
