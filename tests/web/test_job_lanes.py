"""Jobs are not starved: the embedded worker's image lane runs an image while a video job runs, a queued job
says how many jobs run before it, and one flight's many images do not hold up another flight's image
(round robin over flights, app.services.jobs.queue_order)."""

from __future__ import annotations

import time

import pytest
from fastapi.testclient import TestClient

from app import models
from app.db import make_engine, make_session_factory
from app.main import create_app
from app.services import jobs
from tests.web.conftest import bearer, encode, synthetic_rgb, variant, wait_job
from tests.web.test_video_api import make_video


def _upload(c, flight, name, data, mime, options=None):
    r = c.post(f"/api/flights/{flight}/media", headers=bearer("analyst"), files=[("files", (name, data, mime))],
               data={"video": options} if options else None)
    assert r.status_code == 200, r.text
    return r.json()[0]


@pytest.mark.video
def test_an_image_finishes_while_a_video_runs(settings, tmp_path):
    video = make_video(tmp_path / "long.mp4", frames=240).read_bytes()
    with TestClient(create_app(settings)) as c:
        flight = c.post("/api/flights", json={"name": "lanes"}, headers=bearer("analyst")).json()["id"]
        v = _upload(c, flight, "long.mp4", video, "video/mp4", '{"rate_fps": null, "window": 6}')
        video_job = v["prediction"]["job"]["id"]
        deadline = time.monotonic() + 30
        while c.get(f"/api/jobs/{video_job}", headers=bearer("analyst")).json()["status"] != "running":
            assert time.monotonic() < deadline, "the video job did not start"
            time.sleep(0.02)
        img = _upload(c, flight, "a.jpg", encode(synthetic_rgb()), "image/jpeg")
        done = wait_job(lambda p: c.get(p, headers=bearer("analyst")), img["prediction"]["job"]["id"])
        assert done["status"] == "done"
        assert c.get(f"/api/jobs/{video_job}", headers=bearer("analyst")).json()["status"] == "running", \
            "the image waited for the whole video"
        c.post(f"/api/jobs/{video_job}/cancel", headers=bearer("analyst"))


def test_queue_order_is_round_robin_over_flights_and_positions_are_shown(settings):
    with TestClient(create_app(settings)) as c:
        c.app.state.groundrisk.worker.stop()  # nothing runs: the queue stays as uploaded
        big = c.post("/api/flights", json={"name": "survey"}, headers=bearer("analyst")).json()["id"]
        small = c.post("/api/flights", json={"name": "other user"}, headers=bearer("analyst")).json()["id"]
        many = [_upload(c, big, f"{i}.jpg", encode(variant(synthetic_rgb(), i)), "image/jpeg") for i in range(5)]
        one = _upload(c, small, "x.jpg", encode(synthetic_rgb()), "image/jpeg")
        ids = [m["prediction"]["job"]["id"] for m in many]
        mine = one["prediction"]["job"]["id"]
        engine = make_engine(settings.database_url)
        with make_session_factory(engine)() as session:
            order = jobs.queue_order(session)
        engine.dispose()
        assert order == [ids[0], mine, *ids[1:]]
        assert c.get(f"/api/jobs/{mine}", headers=bearer("analyst")).json()["queue_position"] == 1
        assert c.get(f"/api/jobs/{ids[4]}", headers=bearer("analyst")).json()["queue_position"] == 5
        gallery = c.get(f"/api/flights/{big}/media", headers=bearer("analyst")).json()
        assert [m["prediction"]["job"]["queue_position"] for m in gallery] == [0, 2, 3, 4, 5]


def test_queue_order_is_round_robin_over_users_within_one_flight(settings):
    """Another user's image in the same flight waits for one of the first user's 5, not for all of them."""
    with TestClient(create_app(settings)) as c:
        c.app.state.groundrisk.worker.stop()
        flight = c.post("/api/flights", json={"name": "shared"}, headers=bearer("analyst")).json()["id"]
        batch = [_upload(c, flight, f"{i}.jpg", encode(variant(synthetic_rgb(), i)), "image/jpeg") for i in range(5)]
        r = c.post(f"/api/flights/{flight}/media", headers=bearer("admin"),
                   files=[("files", ("theirs.jpg", encode(variant(synthetic_rgb(), 9)), "image/jpeg"))])
        (theirs,) = r.json()
        ids = [m["prediction"]["job"]["id"] for m in batch]
        other = theirs["prediction"]["job"]["id"]
        engine = make_engine(settings.database_url)
        with make_session_factory(engine)() as session:
            order = jobs.queue_order(session)
            asked = {j.id: (j.params or {}).get("actor") for j in session.query(models.Job)}
        engine.dispose()
        assert order == [ids[0], other, *ids[1:]]
        assert asked[other] == "admin" and {asked[i] for i in ids} == {"analyst"}
        assert c.get(f"/api/jobs/{other}", headers=bearer("admin")).json()["queue_position"] == 1
