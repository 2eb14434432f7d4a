"""The real server (uvicorn on loopback): the full upload -> prediction -> layer path over HTTP, and the
event loop staying responsive while the worker runs inference on a large image."""

from __future__ import annotations

import statistics
import threading
import time

from tests.web.conftest import encode, synthetic_rgb, wait_job


def test_upload_and_layers_over_http(http):
    health = http.get("/healthz").json()
    assert health["ok"] and health["model"]["name"] == "tiny-test"
    flight = http.post("/api/flights", json={"name": "live"}).json()["id"]
    r = http.post(f"/api/flights/{flight}/media", files=[("files", ("a.jpg", encode(synthetic_rgb()), "image/jpeg"))])
    assert r.status_code == 200
    job = wait_job(http.get, r.json()[0]["prediction"]["job"]["id"])
    assert job["status"] == "done" and job["progress"] == 1.0
    layer = http.get(f"/api/media/{job['media_id']}/layers/overlay.png")
    assert layer.status_code == 200 and layer.content[:8] == b"\x89PNG\r\n\x1a\n"
    assert http.get("/api/media/abc").status_code == 422
    assert http.get("/api/jobs/12345").json() == {"detail": "job 12345 not found"}
    assert "groundrisk" in http.get("/openapi.json").json()["info"]["title"]


def test_requests_stay_fast_during_inference(http, capsys):
    flight = http.post("/api/flights", json={"name": "busy"}).json()["id"]
    data = encode(synthetic_rgb(4000, 3000), quality=85)
    (item,) = http.post(f"/api/flights/{flight}/media", files=[("files", ("big.jpg", data, "image/jpeg"))]).json()
    job_id = item["prediction"]["job"]["id"]
    latencies: list[float] = []
    seen_running = threading.Event()
    while (job := http.get(f"/api/jobs/{job_id}").json())["status"] in ("queued", "running"):
        if job["status"] == "running":
            seen_running.set()
            t0 = time.perf_counter()
            assert http.get("/healthz").status_code == 200
            latencies.append((time.perf_counter() - t0) * 1e3)
        time.sleep(0.05)
    assert job["status"] == "done" and seen_running.is_set() and latencies
    with capsys.disabled():
        print(f"\n/healthz during inference: median {statistics.median(latencies):.1f} ms, "
              f"max {max(latencies):.1f} ms over {len(latencies)} requests")
    assert statistics.median(latencies) < 500
