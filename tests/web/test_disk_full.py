"""Issue 35 LOW: a full disk (a real one: a small tmpfs holding the data dir, filled up) gives a clear 507 that
says so, never a generic 500, for writes, uploads and logins alike; once space is freed everything works again.
Needs to mount a tmpfs (root); skipped elsewhere."""

from __future__ import annotations

import os
import subprocess

import pytest
from fastapi.testclient import TestClient

from app.main import create_app
from tests.web.conftest import PASSWORDS, bearer, encode, make_settings, synthetic_rgb


@pytest.fixture
def small_disk(tmp_path):
    disk = tmp_path / "disk"
    disk.mkdir()
    if os.geteuid() != 0 or subprocess.run(["mount", "-t", "tmpfs", "-o", "size=24m", "tmpfs", str(disk)],
                                           capture_output=True).returncode != 0:
        pytest.skip("needs to mount a tmpfs (root)")
    try:
        yield disk
    finally:
        subprocess.run(["umount", "-l", str(disk)], check=False)


def _fill(disk) -> None:
    with open(disk / "filler", "wb", buffering=0) as f:  # unbuffered: nothing is left to flush (and fail) on close
        try:
            while True:
                f.write(b"\0" * (1 << 16))
        except OSError:
            pass


def test_a_full_disk_answers_507_not_500(small_disk, template_db, tiny_model):
    settings = make_settings(small_disk / "data", template_db, tiny_model)
    with TestClient(create_app(settings), raise_server_exceptions=False) as c:
        assert c.post("/api/flights", json={"name": "before"}, headers=bearer("analyst")).status_code == 201
        _fill(small_disk)
        writes = [c.post("/api/flights", json={"name": f"full {i}", "notes": "n" * 4000},
                         headers=bearer("analyst")) for i in range(30)]
        flight = c.get("/api/flights", headers=bearer("analyst")).json()[0]["id"]
        upload = c.post(f"/api/flights/{flight}/media", headers=bearer("analyst"),
                        files=[("files", ("a.jpg", encode(synthetic_rgb(800, 600)), "image/jpeg"))])
        login = c.post("/login", data={"username": "analyst", "password": "wrong-password"}, follow_redirects=False)
        codes = [r.status_code for r in writes] + [upload.status_code, login.status_code]
        assert 500 not in codes and 507 in codes, codes
        full = next(r for r in [*writes, upload, login] if r.status_code == 507)
        assert "disk is full" in full.text
        (small_disk / "filler").unlink()
        assert c.post("/api/flights", json={"name": "after"}, headers=bearer("analyst")).status_code == 201
        ok = c.post("/login", data={"username": "analyst", "password": PASSWORDS["analyst"]}, follow_redirects=False)
        assert ok.status_code == 303
