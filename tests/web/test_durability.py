"""Killing the server (SIGKILL) in the middle of an inference job: after a restart the job is re-run,
no half rows or temp files remain, and every stored file is referenced by a row."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import httpx
from sqlalchemy import text

from tests.web.conftest import bearer, connect, encode, free_port, synthetic_rgb, wait_job

ROOT = Path(__file__).resolve().parents[2]


def _serve(settings, port: int, log: Path) -> subprocess.Popen:
    env = {**os.environ, "GROUNDRISK_DATA_DIR": str(settings.data_dir), "GROUNDRISK_MODEL": str(settings.model),
           "GROUNDRISK_DATABASE_URL": settings.database_url, "GROUNDRISK_THREADS": "1"}
    with log.open("ab") as err:  # the child keeps its own copy of the descriptor
        proc = subprocess.Popen([sys.executable, "-m", "app.cli", "serve", "--port", str(port)], cwd=ROOT,
                                env=env, stdout=subprocess.DEVNULL, stderr=err)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        try:
            if httpx.get(f"http://127.0.0.1:{port}/healthz", timeout=2).status_code == 200:
                return proc
        except httpx.TransportError:
            time.sleep(0.1)
    proc.kill()
    raise AssertionError("server did not start")


def test_sigkill_mid_job_then_restart_recovers(settings, tmp_path):
    port = free_port()
    log = tmp_path / "server.log"
    proc = _serve(settings, port, log)
    url = f"http://127.0.0.1:{port}"
    try:
        with httpx.Client(base_url=url, headers=bearer("analyst"), timeout=30) as c:
            flight = c.post("/api/flights", json={"name": "crash"}).json()["id"]
            big = encode(synthetic_rgb(4000, 3000), quality=85)
            (item,) = c.post(f"/api/flights/{flight}/media", files=[("files", ("big.jpg", big, "image/jpeg"))]).json()
            job_id = item["prediction"]["job"]["id"]
            deadline = time.monotonic() + 60
            while (r := c.get(f"/api/jobs/{job_id}")).json().get("status") != "running":
                assert r.status_code == 200, (r.status_code, r.text, log.read_text()[-2000:])
                assert time.monotonic() < deadline, "job never started"
                time.sleep(0.02)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)

    with connect(settings) as db:
        assert db.scalar(text("select status from job where id = :id"), {"id": job_id}) == "running"

    proc = _serve(settings, port, log)
    try:
        with httpx.Client(base_url=url, headers=bearer("analyst"), timeout=30) as c:
            job = wait_job(c.get, job_id, timeout=120)
            assert job["status"] == "done"
            media = c.get(f"/api/media/{job['media_id']}").json()
            assert media["prediction"]["status"] == "done"
    finally:
        proc.terminate()
        proc.wait(10)

    files = [p for p in (settings.data_dir / "files").rglob("*") if p.is_file()]
    assert not [p for p in files if p.name.endswith(".tmp")]
    with connect(settings) as db:
        refs = set(db.scalars(text("select sha256 from media")))
        refs |= {r for row in db.execute(text("select mask_sha256, confidence_sha256, probs_sha256 from prediction"))
                 for r in row if r}
        assert db.scalar(text("select count(*) from prediction where status = 'done' and mask_sha256 is null")) == 0
    for p in files:
        assert p.name.split(".")[0].split("_")[0] in refs, f"orphan file {p}"
