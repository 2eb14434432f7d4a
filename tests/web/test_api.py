"""JSON API against a real database (SQLite, or PostgreSQL): flights, uploads, background prediction, layers,
risk tables."""

from __future__ import annotations

import io

import numpy as np
from PIL import Image

from app.risk.tables import default_table
from app.storage import Storage
from tests.web.conftest import connect, encode, synthetic_rgb, wait_job


def new_flight(client, name="Test flight") -> int:
    r = client.post("/api/flights", json={"name": name, "altitude_m": 30, "camera": "test cam"})
    assert r.status_code == 201, r.text
    return r.json()["id"]


def upload(client, flight_id, files):
    return client.post(f"/api/flights/{flight_id}/media", files=[("files", f) for f in files])


def png_size(data: bytes) -> tuple[int, int]:
    img = Image.open(io.BytesIO(data))
    img.load()
    assert img.format == "PNG"
    return img.size


def uploaded_done(client) -> dict:
    flight = new_flight(client)
    r = upload(client, flight, [("scene.jpg", encode(synthetic_rgb()), "image/jpeg")])
    assert r.status_code == 200, r.text
    (item,) = r.json()
    assert wait_job(client.get, item["prediction"]["job"]["id"])["status"] == "done"
    return client.get(f"/api/media/{item['id']}").json()


def test_healthz_names_the_model(client, tiny_model):
    body = client.get("/healthz").json()
    assert body["ok"] is True
    assert body["model"]["name"] == "tiny-test" and len(body["model"]["sha256"]) == 64


def test_flights_create_list_and_validate(client):
    fid = new_flight(client, "<b>north field</b>")
    flights = client.get("/api/flights").json()
    assert [f["name"] for f in flights] == ["<b>north field</b>"] and flights[0]["id"] == fid
    r = client.post("/api/flights", json={"name": ""})
    assert r.status_code == 422 and "name" in r.json()["detail"]
    assert client.get("/api/flights/999").json() == {"detail": "flight 999 not found"}
    page = client.get(f"/flights/{fid}", headers={"accept": "text/html"}).text
    assert "&lt;b&gt;north field&lt;/b&gt;" in page and "<b>north field</b>" not in page


def test_upload_predict_and_every_layer(client):
    media = uploaded_done(client)
    pred = media["prediction"]
    assert pred["status"] == "done" and pred["model_name"] == "tiny-test" and len(pred["model_sha256"]) == 64
    assert set(pred["timings_ms"]) >= {"inference", "postprocess"} and len(pred["class_shares"]) == 24
    assert abs(sum(media["risk"]["level_shares"]) - 1) < 1e-6
    mid = media["id"]
    for layer in ("class", "risk", "confidence", "overlay"):
        r = client.get(f"/api/media/{mid}/layers/{layer}.png")
        assert r.status_code == 200 and r.headers["content-type"] == "image/png"
        assert png_size(r.content) == (300, 200), layer
        small = client.get(f"/api/media/{mid}/layers/{layer}.png?size=100")
        assert png_size(small.content) == (256, 171), layer
    for kind in ("classes", "confidence"):
        assert png_size(client.get(f"/api/media/{mid}/data/{kind}.png").content) == (300, 200)
    assert client.get(f"/api/media/{mid}/layers/bogus.png").status_code == 422
    image = client.get(f"/api/media/{mid}/image?size=256")
    assert Image.open(io.BytesIO(image.content)).size == (256, 171)


def test_layer_etag_revalidates(client):
    mid = uploaded_done(client)["id"]
    r = client.get(f"/api/media/{mid}/layers/risk.png")
    again = client.get(f"/api/media/{mid}/layers/risk.png", headers={"if-none-match": r.headers["etag"]})
    assert again.status_code == 304


def test_risk_layer_follows_the_table_version(client):
    media = uploaded_done(client)
    default = client.get("/api/risk-tables").json()[0]
    levels = [e["level"] for e in default["entries"]]
    present = int(np.argmax(media["prediction"]["class_shares"]))
    new_level = 5 if levels[present] != 5 else 0
    entries = [{"class_id": i, "level": new_level if i == present else lv} for i, lv in enumerate(levels)]
    created = client.post("/api/risk-tables", json={"name": default["name"], "note": "test", "entries": entries})
    assert created.status_code == 201
    table = created.json()
    assert table["version"] == default["version"] + 1 and table["diff"][0]["class_id"] == present
    base = np.asarray(Image.open(io.BytesIO(client.get(f"/api/media/{media['id']}/layers/risk.png").content)))
    other = np.asarray(Image.open(io.BytesIO(
        client.get(f"/api/media/{media['id']}/layers/risk.png?table={table['id']}").content)))
    assert base.shape == other.shape and (base != other).any()
    shares = client.get(f"/api/media/{media['id']}?table={table['id']}").json()["risk"]
    assert shares["table_id"] == table["id"]
    assert shares["level_shares"][new_level] >= max(media["prediction"]["class_shares"])


def test_bad_uploads_are_refused_by_name_and_leave_nothing(client, settings):
    flight = new_flight(client)
    jpeg = encode(synthetic_rgb())
    big = encode(np.zeros((7000, 6000, 3), np.uint8), "PNG")  # 42 Mpx > the 40 Mpx test limit
    bad = [
        ("empty.jpg", b"", "image/jpeg"),
        ("notes.jpg", b"hello, this is text", "image/jpeg"),
        ("cut.jpg", jpeg[: len(jpeg) // 2], "image/jpeg"),
        ("huge.png", big, "image/png"),
    ]
    r = upload(client, flight, bad)
    assert r.status_code == 422
    errors = {i["filename"]: i["error"] for i in r.json()["items"]}
    assert set(errors) == {"empty.jpg", "notes.jpg", "cut.jpg", "huge.png"}
    assert all(err.startswith(name) for name, err in errors.items())
    assert "empty" in errors["empty.jpg"] and "not an image" in errors["notes.jpg"]
    assert "truncated" in errors["cut.jpg"] and "limit" in errors["huge.png"]
    assert Storage(settings.files_dir).files() == []
    assert client.get(f"/api/flights/{flight}/media").json() == []

    mixed = upload(client, flight, [bad[1], ("good.png", encode(synthetic_rgb(), "PNG"), "image/png")])
    assert mixed.status_code == 207
    items = mixed.json()
    assert "id" not in items[0] and items[0]["filename"] == "notes.jpg" and items[1]["filename"] == "good.png"
    assert [m["filename"] for m in client.get(f"/api/flights/{flight}/media").json()] == ["good.png"]


def test_upload_over_the_byte_limit(client):
    flight = new_flight(client)
    r = upload(client, flight, [("big.png", b"\x89PNG" + b"0" * 8_100_000, "image/png")])
    assert r.status_code == 422 and "big.png: larger than the upload limit" in r.json()["detail"]


def test_upload_reads_exif(client):
    exif = Image.Exif()
    exif[0x010F], exif[0x0110] = "DJI", "FC6310"
    data = encode(synthetic_rgb(), exif=exif.tobytes())
    flight = new_flight(client)
    (item,) = upload(client, flight, [("exif.jpg", data, "image/jpeg")]).json()
    assert item["camera"] == "DJI FC6310"


def test_table_validation_errors_are_422_with_a_message(client):
    entries = [{"class_id": i, "level": 1} for i in range(24)]
    bad_level = [*entries[:3], {"class_id": 3, "level": 9}, *entries[4:]]
    r = client.post("/api/risk-tables", json={"name": "t", "entries": bad_level})
    assert r.status_code == 422 and "level 9 is outside 0..5" in r.json()["detail"]
    r = client.post("/api/risk-tables", json={"name": "t", "entries": entries[:-1]})
    assert r.status_code == 422 and "misses classes" in r.json()["detail"]
    r = client.post("/api/risk-tables", json={"name": "t", "entries": [*entries, entries[0]]})
    assert r.status_code == 422 and "appears twice" in r.json()["detail"]
    r = client.post("/api/risk-tables", json={"name": "t", "entries": [{"class_id": "x", "level": 1}]})
    assert r.status_code == 422 and "entries.0.class_id" in r.json()["detail"]
    r = client.post("/api/risk-tables", content=b"{not json", headers={"content-type": "application/json"})
    assert r.status_code == 422 and isinstance(r.json()["detail"], str)


def test_table_versions_default_export_import(client):
    (seeded,) = client.get("/api/risk-tables").json()
    assert seeded["name"] == "paper-default" and seeded["is_default"] and seeded["version"] == 1
    assert [e["level"] for e in seeded["entries"]] == list(default_table().levels)
    exported = client.get(f"/api/risk-tables/{seeded['id']}/export")
    assert "attachment" in exported.headers["content-disposition"]
    body = exported.json()
    assert set(body) == {"id", "name", "version", "note", "entries"}
    body["entries"][0]["level"] = 3
    v2 = client.post("/api/risk-tables", json={**body, "note": "imported"}).json()
    old = seeded["entries"][0]["level"]
    assert v2["version"] == 2 and v2["diff"] == [{"class_id": 0, "name": "unlabeled", "old": old, "new": 3}]
    same = client.post("/api/risk-tables", json={**body, "note": "saved again without a change"})
    assert same.status_code == 409 and "no change" in same.json()["detail"] and "version 2" in same.json()["detail"]
    assert client.post(f"/api/risk-tables/{v2['id']}/default").json()["is_default"]
    defaults = [t["id"] for t in client.get("/api/risk-tables").json() if t["is_default"]]
    assert defaults == [v2["id"]]
    assert client.post("/api/risk-tables/999/default").status_code == 404


def test_table_versions_are_immutable_in_the_database(client):
    import pytest
    from sqlalchemy import text
    from sqlalchemy.exc import IntegrityError

    with connect(client.app.state.groundrisk.settings) as conn:
        if conn.dialect.name == "sqlite":
            assert conn.execute(text("PRAGMA journal_mode")).scalar() == "wal"
        with pytest.raises(IntegrityError, match="immutable"):
            conn.execute(text("UPDATE risk_table SET levels = '[]'"))


def test_gallery_sort_and_filter(client):
    flight = new_flight(client)
    items = upload(client, flight, [(f"{n}.png", encode(synthetic_rgb(120 + 40 * i, 90), "PNG"), "image/png")
                                    for i, n in enumerate(["b", "a", "c"])]).json()
    for m in items:
        wait_job(client.get, m["prediction"]["job"]["id"])
    names = [m["filename"] for m in client.get(f"/api/flights/{flight}/media?sort=name").json()]
    assert names == ["a.png", "b.png", "c.png"]
    by_person = client.get(f"/api/flights/{flight}/media?sort=person_share&desc=true").json()
    shares = [m["risk"]["person_share"] for m in by_person]
    assert shares == sorted(shares, reverse=True)
    assert client.get(f"/api/flights/{flight}/media?status=failed").json() == []
    assert len(client.get(f"/api/flights/{flight}/media?min_level=0").json()) == 3
    assert client.get(f"/api/flights/{flight}/media?min_level=9").status_code == 422
    media = client.get(f"/api/media/{items[1]['id']}").json()
    assert media["prev_id"] == items[0]["id"] and media["next_id"] == items[2]["id"]
    flights = client.get("/api/flights").json()
    assert flights[0]["media_count"] == 3 and flights[0]["status_counts"] == {"done": 3}


def test_layers_before_the_prediction_is_done_are_409(client):
    flight = new_flight(client)
    client.app.state.groundrisk.worker.stop()
    (item,) = upload(client, flight, [("x.jpg", encode(synthetic_rgb()), "image/jpeg")]).json()
    r = client.get(f"/api/media/{item['id']}/layers/risk.png")
    assert r.status_code == 409 and "queued" in r.json()["detail"]
    assert client.post(f"/api/jobs/{item['prediction']['job']['id']}/retry").status_code == 409


def test_pages_render(client):
    media = uploaded_done(client)
    for path in ("/", f"/flights/{media['flight_id']}", f"/media/{media['id']}", "/risk-tables", "/docs"):
        assert client.get(path).status_code == 200, path
    r = client.get("/media/999", headers={"accept": "text/html"})
    assert r.status_code == 404 and "media 999 not found" in r.text


def test_hostile_requests_get_4xx_json(client):
    flight = new_flight(client)
    cases = [
        client.post(f"/api/flights/{flight}/media", data={"files": "not a file"}),
        client.post(f"/api/flights/{flight}/media"),
        client.post("/api/flights/999/media", files=[("files", ("a.jpg", b"x", "image/jpeg"))]),
        client.get("/api/media/-1"),
        client.get("/api/media/1/layers/risk.png?size=0"),
        client.get("/api/media/1/layers/risk.png?table=abc"),
        client.get(f"/api/flights/{flight}/media?sort=bogus"),
        client.get(f"/api/flights/{flight}/media?table=999"),
        client.post("/api/flights", json={"name": "x", "altitude_m": "high"}),
        client.post("/api/flights", json=["not", "an", "object"]),
        client.post("/api/risk-tables", json={"name": "x" * 101, "entries": []}),
        client.post("/api/jobs/1/retry"),
    ]
    for r in cases:
        assert 400 <= r.status_code < 500, (r.request.url, r.status_code, r.text)
        assert isinstance(r.json()["detail"], str), r.text
    odd = upload(client, flight, [("../../etc/pass\\wd\u00e9.jpg", encode(synthetic_rgb()), "image/jpeg")])
    assert odd.status_code == 200 and odd.json()[0]["filename"] == "wd\u00e9.jpg"
