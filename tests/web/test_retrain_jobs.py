"""Retraining is a job (kind ``retrain``, issue 15): POST /api/models/retrain queues it (one at a time), the
embedded worker's training lane runs it with progress and registers a model version; it survives a restart
(queued, or left running by a killed process: re-queued and finished by the next start; running at a shutdown:
put back and resumed from its checkpoint); a cancel stops it with no model registered; an image still finishes
while it runs. Tiny: two accepted labels, a 96 x 64 lite0-segformer, no base set."""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import text

from app.jobs.worker import LANES
from app.main import create_app
from app.ml.backends import onnx_state_dict
from app.services import job_kinds, jobs
from app.services.retraining import BASE_PER_EPOCH, KEEP_START
from tests.web.conftest import accepted_labels, bearer, connect, encode, make_settings, synthetic_rgb, wait_job

pytestmark = pytest.mark.torch

torch = pytest.importorskip("torch")


@pytest.fixture
def settings(tmp_path, template_db, lite0_model):
    return replace(make_settings(tmp_path / "data", template_db, lite0_model), training_data=tmp_path / "no-base-set")


def own_versions(c) -> list[dict]:
    return [v for v in c.get("/api/models", headers=bearer("analyst")).json() if v["source"] != "shipped"]


def wait_for(c, job_id: int, check, timeout: float = 60.0) -> dict:
    """Poll the job until ``check(job)``."""
    deadline = time.monotonic() + timeout
    while not check(job := c.get(f"/api/jobs/{job_id}", headers=bearer("analyst")).json()):
        assert time.monotonic() < deadline, job
        time.sleep(0.02)
    return job


def test_every_kind_has_a_runner_and_a_lane_and_retraining_has_its_own():
    assert set(job_kinds.KINDS) == {k for _, kinds in LANES for k in kinds} == {"predict", "video", "retrain", "ortho"}
    lanes = dict(LANES)
    assert lanes["training"] == ("retrain",)
    assert all("retrain" not in kinds for name, kinds in lanes.items() if name != "training")


def test_a_retrain_request_cannot_name_a_server_path(settings):
    """The base set is the server's GROUNDRISK_TRAINING_DATA and the output its data dir: a request naming a path
    is refused and queues nothing."""
    with TestClient(create_app(settings)) as c:
        for key in ("data_root", "training_data", "out_dir"):
            r = c.post("/api/models/retrain", json={"epochs": 1, key: "/etc"}, headers=bearer("admin"))
            assert r.status_code == 422 and key in r.json()["detail"], r.text
        assert c.get("/api/models/retrain", headers=bearer("analyst")).json()["state"] == "idle"


def test_retrain_job_runs_to_done_with_progress_and_registers_a_version(settings, lite0_model):
    with TestClient(create_app(settings)) as c:
        assert c.get("/api/models/retrain", headers=bearer("analyst")).json()["state"] == "idle"
        accepted_labels(c, n=3)  # one of the three is held out of training to compare old and new on
        (base,) = own_versions(c)
        r = c.post("/api/models/retrain", json={"epochs": 3}, headers=bearer("admin"))
        assert r.status_code == 202 and r.json()["state"] in ("queued", "running"), r.text
        job_id = r.json()["job"]["id"]
        # one at a time: a second request gets the same job
        again = c.post("/api/models/retrain", json={"epochs": 5}, headers=bearer("admin"))
        assert again.status_code == 202 and again.json()["job"]["id"] == job_id
        seen = []
        deadline = time.monotonic() + 180
        while (s := c.get("/api/models/retrain", headers=bearer("analyst")).json())["state"] in ("queued", "running"):
            assert time.monotonic() < deadline, s
            seen.append((s["job"]["progress"], s["job"]["stage"]))
            time.sleep(0.02)
        assert s["state"] == "done", s
        assert any(p > 0 for p, _ in seen) and any(stage.startswith("training: epoch") for _, stage in seen), seen
        job = s["job"]
        assert job["kind"] == "retrain" and job["media_id"] is None and job["prediction_id"] is None
        assert job["params"] == {"epochs": 3, "max_minutes": 30.0, "flight": None, "actor": "admin"}
        assert job["progress"] == 1.0 and job["result"]["model_version"] == s["model_version"]
        summary = job["result"]["metrics"]
        assert set(summary["corrected"]) == set(summary["held_out"]) == {"before", "after"} and summary["epochs"] == 3
        assert summary["verdict"]["status"] in ("better", "worse") and "1 held-out" in summary["verdict"]["reason"]
        (new,) = [v for v in own_versions(c) if v["id"] != base["id"]]
        training = new["metrics"]["training"]
        assert len(training["labels"]) == 2 and len(training["held_out"]) == 1
        assert training["held_out"][0]["label_id"] not in {x["label_id"] for x in training["labels"]}
        held = new["metrics"]["held_out"]
        assert held["images"] == 1 and held["before"]["pixels"] == held["after"]["pixels"] > 0
        assert new["id"] == s["model_version"] and new["source"] == "retrain" and not new["is_active"]
        assert new["parent_id"] == base["id"] and new["created_by"] == "admin"
        out = settings.data_dir / "models" / f"retrain-{job_id}"
        assert (out / "retrain.json").is_file()
        # what it registers is the trained weights blended with the active model's (KEEP_START of them)
        assert training["keep_start"] == KEEP_START > 0 and training["base_per_epoch"] == BASE_PER_EPOCH
        (onnx_path,) = out.glob("*.onnx")
        registered, start = onnx_state_dict(onnx_path), onnx_state_dict(lite0_model)
        trained = torch.load(out / "run" / "best.pt", weights_only=False)["model"]
        weights = [k for k, v in trained.items() if v.is_floating_point() and k in registered]
        assert len(weights) > 100 and any(not np.allclose(trained[k].numpy(), start[k]) for k in weights)
        for k in weights:
            np.testing.assert_allclose(registered[k], KEEP_START * start[k] + (1 - KEEP_START) * trained[k].numpy(),
                                       rtol=1e-5, atol=1e-6)
        events = c.get("/api/audit", headers=bearer("admin")).json()
        events = events["events"] if isinstance(events, dict) else events
        actions = {(e["action"], e["actor"]) for e in events}
        assert {("model.retrain", "admin"), ("model.register", "admin")} <= actions


def test_a_retrain_job_survives_a_restart(settings):
    """Queued with the worker stopped, then left 'running' as a killed server leaves it: the next start re-queues
    it and runs it to the end."""
    with TestClient(create_app(settings)) as c:
        accepted_labels(c)
        c.app.state.groundrisk.worker.stop()
        job_id = c.post("/api/models/retrain", json={"epochs": 1}, headers=bearer("admin")).json()["job"]["id"]
        time.sleep(0.5)
        assert c.get(f"/api/jobs/{job_id}", headers=bearer("analyst")).json()["status"] == "queued"
    with connect(settings) as db:
        db.execute(text("update job set status = 'running', attempts = 1 where id = :id"), {"id": job_id})
        db.commit()
    with TestClient(create_app(settings)) as c:
        job = wait_job(lambda p: c.get(p, headers=bearer("analyst")), job_id, timeout=180)
        assert job["status"] == "done" and job["attempts"] == 2, job
        state = c.get("/api/models/retrain", headers=bearer("analyst")).json()
        assert state["model_version"] == job["result"]["model_version"]


def test_shutdown_puts_a_running_retrain_back_and_a_cancel_stops_it_without_a_model(settings):
    """A server stopped mid-training puts the job back in the queue (its checkpoint written); the next start
    resumes it, an image finishes meanwhile (the training lane holds up no one), and a cancel ends it cancelled,
    nothing registered, its files removed."""
    long = {"epochs": 1000, "max_minutes": 2}
    with TestClient(create_app(settings)) as c:
        flight = accepted_labels(c)
        job_id = c.post("/api/models/retrain", json=long, headers=bearer("admin")).json()["job"]["id"]
        wait_for(c, job_id, lambda j: j["status"] == "running" and j["stage"].startswith("training:"))
    out = settings.data_dir / "models" / f"retrain-{job_id}"
    with connect(settings) as db:
        status, stage = db.execute(text("select status, stage from job where id = :id"), {"id": job_id}).one()
    assert status == "queued" and stage.startswith("interrupted at "), (status, stage)
    assert (out / "run" / "last.pt").is_file()

    with TestClient(create_app(settings)) as c:
        job = wait_for(c, job_id, lambda j: j["status"] == "running" and j["stage"].startswith("training:"))
        assert job["attempts"] == 2 and "resumed at iter" in (out / "run" / "train.log").read_text()
        (item,) = c.post(f"/api/flights/{flight}/media", headers=bearer("analyst"),
                         files=[("files", ("new.jpg", encode(synthetic_rgb()), "image/jpeg"))]).json()
        image = wait_job(lambda p: c.get(p, headers=bearer("analyst")), item["prediction"]["job"]["id"])
        assert image["status"] == "done"
        assert c.get(f"/api/jobs/{job_id}", headers=bearer("analyst")).json()["status"] == "running", \
            "the image waited for the retrain"
        r = c.post(f"/api/jobs/{job_id}/cancel", headers=bearer("analyst"))  # analysts cancel videos, not retrains
        assert r.status_code == 403 and "admin" in r.json()["detail"], r.text
        r = c.post(f"/api/jobs/{job_id}/cancel", headers=bearer("admin"))
        assert r.status_code == 200 and r.json()["status"] in ("cancelling", "cancelled"), r.text
        job = wait_for(c, job_id, lambda j: j["status"] not in ("running", "cancelling"))
        assert job["status"] == "cancelled" and job["stage"].startswith("cancelled at "), job
        assert job["result"] is None and len(own_versions(c)) == 1
        state = c.get("/api/models/retrain", headers=bearer("analyst")).json()
        assert state["state"] == "cancelled" and "model_version" not in state
        assert not out.exists()
        assert c.post(f"/api/jobs/{job_id}/cancel", headers=bearer("admin")).status_code == 409
        # a new request after the cancel makes a new job; a queued one is cancelled at once
        c.app.state.groundrisk.worker.stop()
        queued = c.post("/api/models/retrain", json=long, headers=bearer("admin")).json()["job"]
        assert queued["id"] != job_id and queued["status"] == "queued"
        assert c.post(f"/api/jobs/{queued['id']}/cancel", headers=bearer("admin")).json()["status"] == "cancelled"


def test_keep_alive_refreshes_a_running_jobs_heartbeat_without_progress(settings):
    """A long step with no progress (a retrain's evaluation) keeps its heartbeat fresh from a side thread."""
    from app.db import make_engine, make_session_factory
    from app.models import Job

    engine = make_engine(settings.database_url)
    try:
        with make_session_factory(engine)() as session:
            job = Job(kind="retrain", status="running", params={"epochs": 1}, progress=0.0, stage="evaluating")
            session.add(job)
            session.commit()
            before = job.heartbeat_at
            with jobs.keep_alive(session, job, every_s=0.05):
                time.sleep(0.4)
            session.refresh(job)
            assert job.heartbeat_at is not None and (before is None or job.heartbeat_at > before)
            beaten = job.heartbeat_at
            time.sleep(0.2)  # the thread stopped with the block
            session.refresh(job)
            assert job.heartbeat_at == beaten
    finally:
        engine.dispose()
