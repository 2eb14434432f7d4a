"""Re-processing with the active model (issue 38): an image's new prediction beside the old one (labels kept,
the history names each prediction's model), a flight's uploads at once, and a duplicate upload refused with a
link to the media that already holds the file. Real SQLite file, real tiny ONNX models, real worker."""

from __future__ import annotations

import numpy as np

from app.db import make_engine, make_session_factory
from app.ml.model_card import load_card
from app.risk.render import encode_png
from app.services import model_versions
from tests.conftest import make_tiny_model
from tests.web.conftest import bearer, encode, synthetic_rgb, wait_job


def get(c, path):
    return c.get(path, headers=bearer("analyst"))


def post(c, path, role: str = "analyst", **kw):
    return c.post(path, headers=bearer(role), **kw)


def upload_done(c, flight: int, name: str, rgb: np.ndarray) -> dict:
    r = post(c, f"/api/flights/{flight}/media", files=[("files", (name, encode(rgb), "image/jpeg"))])
    assert r.status_code == 200, r.text
    (item,) = r.json()
    assert wait_job(lambda p: get(c, p), item["prediction"]["job"]["id"])["status"] == "done"
    return get(c, f"/api/media/{item['id']}").json()


def activate_other_model(c, settings, seed: int = 5) -> int:
    """Register a second real tiny model (other weights) in the installation's database and make it active
    through the API of ``c`` (TestClient or httpx.Client on the live server); its version id."""
    folder = settings.data_dir / "models" / f"other-{seed}"
    folder.mkdir(parents=True)
    path = make_tiny_model(folder / "other.onnx", seed=seed)
    engine = make_engine(settings.database_url)
    try:
        with make_session_factory(engine)() as session:
            version_id = model_versions.register(session, load_card(path), path, source="retrain").id
    finally:
        engine.dispose()
    r = c.post(f"/api/models/{version_id}/activate", headers=bearer("admin"))
    assert r.status_code == 200, r.text
    return version_id


def new_flight(c, name: str = "re-process") -> int:
    return c.post("/api/flights", json={"name": name}, headers=bearer("analyst")).json()["id"]


def test_reprocess_an_image_keeps_its_label_and_names_both_models(app_client, settings):
    c = app_client
    media = upload_done(c, new_flight(c), "044.jpg", synthetic_rgb())
    first = media["prediction"]
    ids = np.full((media["height"], media["width"]), 3, np.uint8)
    ids[20:60, 30:90] = 15
    r = c.post(f"/api/media/{media['id']}/labels", data={"parent": f"prediction:{first['id']}"},
               files={"mask": ("m.png", encode_png(ids), "image/png")}, headers=bearer("annotator"))
    assert r.status_code == 201, r.text
    other = activate_other_model(c, settings)

    assert post(c, f"/api/media/{media['id']}/process", json={"rate_fps": 2}).status_code == 422
    assert c.post(f"/api/media/{media['id']}/process", headers=bearer("annotator")).status_code == 403
    r = c.post(f"/api/media/{media['id']}/process", headers=bearer("analyst"))
    assert r.status_code == 202, r.text
    assert wait_job(lambda p: get(c, p), r.json()["id"])["status"] == "done"

    after = get(c, f"/api/media/{media['id']}").json()
    assert after["prediction"]["id"] != first["id"] and after["prediction"]["model_version_id"] == other
    history = after["history"]
    assert [h["id"] for h in history] == [first["id"], after["prediction"]["id"]]
    assert history[0]["model_version_id"] == first["model_version_id"] != other
    assert history[0]["label_versions"] == [1] and history[1]["label_versions"] == []
    labels = get(c, f"/api/media/{media['id']}/labels").json()
    assert [(lab["version"], lab["prediction_id"]) for lab in labels] == [(1, first["id"])]
    assert get(c, f"/api/media/{media['id']}/layers/risk.png?source=prediction").status_code == 200
    audit = c.get(f"/api/audit?object_type=media&object_id={media['id']}", headers=bearer("admin")).json()
    events = audit["items"] if isinstance(audit, dict) else audit
    assert [e["after"] for e in events if e["action"] == "media.process"] == [f"prediction {history[1]['id']}"]


def test_reprocess_a_flight_with_the_active_model_skips_what_it_made(app_client, settings):
    c = app_client
    flight = new_flight(c)
    a = upload_done(c, flight, "a.jpg", synthetic_rgb())
    b = upload_done(c, flight, "b.jpg", np.roll(synthetic_rgb(), 40, axis=1))
    assert c.post(f"/api/flights/{flight}/process", headers=bearer("analyst")).json()["queued"] == []  # all current
    other = activate_other_model(c, settings)
    r = c.post(f"/api/flights/{flight}/process", headers=bearer("analyst"))
    assert r.status_code == 202, r.text
    out = r.json()
    assert sorted(out["queued"]) == sorted([a["id"], b["id"]]) and len(out["jobs"]) == 2
    for job in out["jobs"]:
        assert wait_job(lambda p: get(c, p), job)["status"] == "done"
    for m in (a, b):
        assert get(c, f"/api/media/{m['id']}").json()["prediction"]["model_version_id"] == other
    again = c.post(f"/api/flights/{flight}/process", headers=bearer("analyst")).json()
    assert again["queued"] == [] and sorted(again["current"]) == sorted([a["id"], b["id"]])
    assert c.post(f"/api/flights/{flight}/process", headers=bearer("regulator")).status_code == 403
    assert c.post("/api/flights/9999/process", headers=bearer("analyst")).status_code == 404


def test_a_duplicate_upload_names_the_media_that_holds_it(app_client):
    c = app_client
    flight = new_flight(c)
    data = encode(synthetic_rgb())
    first = upload_done(c, flight, "044.jpg", synthetic_rgb())
    assert first["sha256"]
    r = post(c, f"/api/flights/{flight}/media", files=[("files", ("copy.jpg", data, "image/jpeg"))])
    assert r.status_code == 409, r.text
    (item,) = r.json()["items"]
    assert item["media_id"] == first["id"] and "already in this flight as 044.jpg" in item["error"]

    new = encode(np.roll(synthetic_rgb(), 25, axis=0))
    r = c.post(f"/api/flights/{flight}/media", headers=bearer("analyst"),
               files=[("files", ("n1.jpg", new, "image/jpeg")), ("files", ("n2.jpg", new, "image/jpeg")),
                      ("files", ("again.jpg", data, "image/jpeg"))])
    assert r.status_code == 207, r.text
    stored, twin, again = r.json()
    assert stored["filename"] == "n1.jpg" and twin["media_id"] == stored["id"] and again["media_id"] == first["id"]
    assert [m["filename"] for m in get(c, f"/api/flights/{flight}/media").json()] == ["044.jpg", "n1.jpg"]
    other = new_flight(c, "another flight")  # the same file in another flight is stored
    assert c.post(f"/api/flights/{other}/media", headers=bearer("analyst"),
                  files=[("files", ("044.jpg", data, "image/jpeg"))]).status_code == 200
