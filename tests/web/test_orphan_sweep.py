"""Files a crash left without a row (written, then the process died before the commit) are swept at start
once older than the grace period; every file a row names, and young files, stay."""

from __future__ import annotations

import os
import time

from fastapi.testclient import TestClient
from sqlalchemy import text

from app.db import make_engine, make_session_factory
from app.main import create_app
from app.services.stored_files import ORPHAN_GRACE_S, referenced
from app.storage import Storage
from tests.web.conftest import bearer, encode, synthetic_rgb, wait_job


def test_orphans_swept_referenced_and_young_files_kept(settings):
    with TestClient(create_app(settings)) as c:
        flight = c.post("/api/flights", json={"name": "sweep"}, headers=bearer("analyst")).json()["id"]
        (item,) = c.post(f"/api/flights/{flight}/media", headers=bearer("analyst"),
                         files=[("files", ("big.jpg", encode(synthetic_rgb(2400, 1600)), "image/jpeg"))]).json()
        wait_job(lambda p: c.get(p, headers=bearer("analyst")), item["prediction"]["job"]["id"])
    storage = Storage(settings.files_dir)
    kept = storage.files()
    old = time.time() - ORPHAN_GRACE_S - 60
    for path in kept:  # referenced files as old as the orphans: age alone does not sweep them
        os.utime(path, (old, old))
    orphan_image = storage.path("image", "ab" * 32, ".jpg")
    orphan_preview = storage.path("preview", "ab" * 32 + "_256")
    orphan_mask = storage.path("mask", "cd" * 32)
    young = storage.path("probs", "ef" * 32)
    for path in (orphan_image, orphan_preview, orphan_mask, young):
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(b"left by a crash")
    for path in (orphan_image, orphan_preview, orphan_mask):
        os.utime(path, (old, old))

    with TestClient(create_app(settings)) as c:
        assert c.get(f"/api/media/{item['id']}/layers/risk.png", headers=bearer("analyst")).status_code == 200
    assert not orphan_image.exists() and not orphan_preview.exists() and not orphan_mask.exists()
    assert young.exists() and all(p.exists() for p in kept)
    assert any("preview" in str(p) for p in kept)  # previews of the image (named <sha>_<size>) are kept
    engine = make_engine(settings.database_url)
    with make_session_factory(engine)() as session:
        refs = referenced(lambda sql: session.execute(text(sql)).all())
    engine.dispose()
    assert {kind for _, _, kinds, _ in refs for kind in kinds} >= {"image", "mask", "confidence", "probs"}
