"""Without a model the server starts, says so, and jobs fail with that message until retried."""

from __future__ import annotations

from fastapi.testclient import TestClient

from app.config import Settings
from app.main import create_app
from app.services.predictions import ModelHandle
from tests.web.conftest import encode, login, make_settings, synthetic_rgb, wait_job


def test_no_model_installed(tmp_path, template_db, tiny_model):
    settings = make_settings(tmp_path / "data", template_db, tmp_path / "missing.onnx")
    with TestClient(create_app(settings)) as client:
        login(client, "analyst")
        health = client.get("/healthz").json()
        assert health["ok"] and health["model"] is None and health["model_status"].startswith("no model installed")
        assert "No model installed" in client.get("/").text
        flight = client.post("/api/flights", json={"name": "f"}).json()["id"]
        (item,) = client.post(f"/api/flights/{flight}/media",
                              files=[("files", ("a.jpg", encode(synthetic_rgb()), "image/jpeg"))]).json()
        job = wait_job(client.get, item["prediction"]["job"]["id"])
        assert job["status"] == "failed" and "no model installed" in job["error"]
        media = client.get(f"/api/media/{item['id']}").json()
        assert media["prediction"]["status"] == "failed" and "missing.onnx" in media["prediction"]["error"]

        state = client.app.state.groundrisk  # install a model, then retry the failed job
        state.worker.runtime.model.segmenter = ModelHandle.load(Settings(model=tiny_model)).segmenter
        retried = client.post(f"/api/jobs/{job['id']}/retry")
        assert retried.status_code == 200 and retried.json()["status"] == "queued"
        done = wait_job(client.get, job["id"])
        assert done["status"] == "done" and done["attempts"] == 2
