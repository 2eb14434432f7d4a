"""Deleting media and flights: everything that hangs off them goes in one audited transaction, a running job
blocks it with a 409, annotators and regulators cannot, and the files no row names any more are swept."""

from __future__ import annotations

import numpy as np
from sqlalchemy import text

from app.risk.render import encode_png
from tests.web.conftest import bearer, connect, encode, synthetic_rgb, variant, wait_job


def _image(c, fid, k: int = 0) -> dict:
    (item,) = c.post(f"/api/flights/{fid}/media", headers=bearer("analyst"),
                     files=[("files", ("d.png", encode(variant(synthetic_rgb(), k), "PNG"), "image/png"))]).json()
    wait_job(lambda p: c.get(p, headers=bearer("analyst")), item["prediction"]["job"]["id"])
    return item


def test_delete_a_media_with_its_labels_and_then_a_flight(app_client, settings):
    c = app_client
    fid = c.post("/api/flights", json={"name": "to delete"}, headers=bearer("analyst")).json()["id"]
    first, second = _image(c, fid), _image(c, fid, 1)
    ids = np.full((200, 300), 3, np.uint8)
    r = c.post(f"/api/media/{first['id']}/labels", data={"parent": f"prediction:{first['prediction']['id']}"},
               files={"mask": ("m.png", encode_png(ids), "image/png")}, headers=bearer("annotator"))
    assert r.status_code == 201
    assert c.delete(f"/api/media/{first['id']}", headers=bearer("annotator")).status_code == 403
    assert c.delete(f"/api/media/{first['id']}", headers=bearer("regulator")).status_code == 403
    gone = c.delete(f"/api/media/{first['id']}", headers=bearer("analyst"))
    assert gone.status_code == 200 and gone.json()["labels"] == 1
    assert c.get(f"/api/media/{first['id']}", headers=bearer("analyst")).status_code == 404
    assert c.get(f"/api/jobs/{first['prediction']['job']['id']}", headers=bearer("analyst")).status_code == 404
    assert [m["id"] for m in c.get(f"/api/flights/{fid}/media", headers=bearer("analyst")).json()] == [second["id"]]
    with connect(settings) as conn:
        assert conn.execute(text("SELECT count(*) FROM label")).scalar() == 0
    assert c.delete(f"/api/flights/{fid}", headers=bearer("analyst")).json() == {"name": "to delete", "media": 1}
    assert c.get(f"/api/flights/{fid}", headers=bearer("analyst")).status_code == 404
    assert c.get(f"/api/media/{second['id']}", headers=bearer("analyst")).status_code == 404
    events = c.get("/api/audit", params={"limit": 1000}, headers=bearer("admin")).json()
    assert {"media.delete", "flight.delete"} <= {e["action"] for e in events}
    assert c.delete("/api/flights/999999", headers=bearer("analyst")).status_code == 404


def test_a_running_job_blocks_the_delete(app_client, settings):
    c = app_client
    fid = c.post("/api/flights", json={"name": "busy"}, headers=bearer("analyst")).json()["id"]
    item = _image(c, fid)
    with connect(settings) as conn:  # as if a worker were running it
        conn.execute(text("UPDATE job SET status = 'running' WHERE id = :i"), {"i": item["prediction"]["job"]["id"]})
        conn.commit()
    r = c.delete(f"/api/media/{item['id']}", headers=bearer("analyst"))
    assert r.status_code == 409 and "running job" in r.json()["detail"]
    assert c.delete(f"/api/flights/{fid}", headers=bearer("analyst")).status_code == 409
    assert c.get(f"/api/media/{item['id']}", headers=bearer("analyst")).status_code == 200
