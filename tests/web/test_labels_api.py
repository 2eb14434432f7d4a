"""Labels (issue 6): save over a parent, 409 on a stale parent, submit/review, export round-trip and
determinism, superpixels, model versions."""

from __future__ import annotations

import hashlib
import io
import json
import zipfile

import cv2
import numpy as np
import pytest
from fastapi.testclient import TestClient

from app.main import create_app
from app.ml.superpixels import decode_ids
from app.risk.render import encode_png
from tests.web.conftest import bearer, encode, synthetic_rgb, wait_job

W, H = 120, 80


@pytest.fixture
def api(settings):
    with TestClient(create_app(settings)) as c:
        yield c


def as_(role):
    return {"headers": bearer(role)}


def upload(api, name="a.png", seed=0):
    flight = api.post("/api/flights", json={"name": "labels"}, **as_("analyst")).json()["id"]
    rgb = np.roll(synthetic_rgb(W, H), seed * 7, axis=1)
    (item,) = api.post(f"/api/flights/{flight}/media", files=[("files", (name, encode(rgb, "PNG"), "image/png"))],
                       **as_("analyst")).json()
    assert wait_job(lambda p: api.get(p, **as_("analyst")), item["prediction"]["job"]["id"])["status"] == "done"
    return flight, item["id"], item["prediction"]["id"]


def prediction_ids(api, media_id):
    data = api.get(f"/api/media/{media_id}/data/classes.png", **as_("analyst")).content
    return cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)


def save(api, media_id, ids, parent, role="annotator"):
    return api.post(f"/api/media/{media_id}/labels", data={"parent": parent},
                    files={"mask": ("mask.png", encode_png(ids), "image/png")}, **as_(role))


def test_save_lineage_conflict_review_and_export(api):
    flight, media_id, pred_id = upload(api)
    pred = prediction_ids(api, media_id)
    ids = pred.copy()
    ids[10:30, 10:40] = 15
    ids[0:5, :] = 255
    r = save(api, media_id, ids, f"prediction:{pred_id}")
    assert r.status_code == 201, r.text
    v1 = r.json()
    assert (v1["version"], v1["author"], v1["status"], v1["prediction_id"]) == (1, "annotator", "draft", pred_id)
    assert v1["changed_share"] == pytest.approx(np.count_nonzero(ids != pred) / ids.size)
    png = api.get(f"/api/labels/{v1['id']}.png", **as_("regulator")).content
    assert np.array_equal(cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_UNCHANGED), ids)

    # two people save over the same parent: the second gets 409 with the newer version
    a = ids.copy()
    a[50:60, 50:60] = 3
    assert save(api, media_id, a, f"label:{v1['id']}").status_code == 201
    b = ids.copy()
    b[60:70, 0:10] = 9
    r = save(api, media_id, b, f"label:{v1['id']}", role="analyst")
    assert r.status_code == 409, r.text
    latest = r.json()["latest"]
    assert latest["version"] == 2 and latest["author"] == "annotator"
    r = save(api, media_id, b, f"label:{latest['id']}", role="analyst")
    assert r.status_code == 201 and r.json()["parent_label_id"] == latest["id"]
    v3 = r.json()
    assert [x["version"] for x in api.get(f"/api/media/{media_id}/labels", **as_("regulator")).json()] == [1, 2, 3]

    # bad masks and roles
    assert save(api, media_id, ids[:10], f"label:{v3['id']}").status_code == 422
    bad = ids.copy()
    bad[0, 0] = 40
    assert "not a class id" in save(api, media_id, bad, f"label:{v3['id']}").json()["detail"]
    assert save(api, media_id, ids, f"label:{v3['id']}", role="regulator").status_code == 403

    # review: only accepted labels are exported
    assert api.get(f"/api/exports/labels.zip?flight={flight}", **as_("regulator")).status_code == 403  # training data
    empty = zipfile.ZipFile(io.BytesIO(api.get(f"/api/exports/labels.zip?flight={flight}", **as_("analyst")).content))
    assert not [n for n in empty.namelist() if n.startswith("labels/")]
    assert api.post(f"/api/labels/{v3['id']}/review", json={"decision": "accept"}, **as_("analyst")).status_code == 409
    assert api.post(f"/api/labels/{v3['id']}/submit", **as_("analyst")).json()["status"] == "submitted"
    assert api.post(f"/api/labels/{v3['id']}/review", json={"decision": "accept"},
                    **as_("annotator")).status_code == 403
    assert api.post(f"/api/labels/{v3['id']}/review", json={"decision": "accept"},
                    **as_("analyst")).status_code == 409  # not one's own label
    r = api.post(f"/api/labels/{v3['id']}/review", json={"decision": "reject"}, **as_("admin"))
    assert r.status_code == 422
    r = api.post(f"/api/labels/{v3['id']}/review", json={"decision": "reject", "comment": "road edge"}, **as_("admin"))
    assert r.json()["status"] == "rejected" and r.json()["review_comment"] == "road edge"
    # a rejected label is not submitted again as it was, nor saved again unchanged (issue 38): corrected, it is v4
    r = api.post(f"/api/labels/{v3['id']}/submit", **as_("analyst"))
    assert r.status_code == 409 and "save a corrected version" in r.json()["detail"], r.text
    r = save(api, media_id, b, f"label:{v3['id']}", role="analyst")
    assert r.status_code == 409 and "no pixel differs from v3" in r.json()["detail"] and "latest" not in r.json()
    b[70:80, 100:120] = 1
    v4 = save(api, media_id, b, f"label:{v3['id']}", role="analyst").json()
    assert api.post(f"/api/labels/{v4['id']}/submit", **as_("analyst")).json()["status"] == "submitted"
    r = api.post(f"/api/labels/{v4['id']}/review", json={"decision": "accept", "comment": "ok"}, **as_("admin"))
    assert r.json()["status"] == "accepted" and r.json()["reviewer"] == "admin"
    gallery = api.get(f"/api/flights/{flight}/media?label_status=accepted", **as_("regulator")).json()
    assert [(m["id"], m["label_status"], m["label_version"]) for m in gallery] == [(media_id, "accepted", 4)]
    assert api.get(f"/api/flights/{flight}/media?label_status=none", **as_("analyst")).json() == []
    audit = api.get("/api/audit?object_type=label", **as_("admin")).json()
    assert {"label.save", "label.submit", "label.rejected", "label.accepted"} <= {e["action"] for e in audit}

    # export round trip and determinism
    one = api.get(f"/api/exports/labels.zip?flight={flight}", **as_("analyst")).content
    two = api.get(f"/api/exports/labels.zip?flight={flight}", **as_("admin")).content
    assert one == two
    zf = zipfile.ZipFile(io.BytesIO(one))
    names = zf.namelist()
    assert names == sorted(names) and {"class_dict.csv", "manifest.json", "coco.json"} <= set(names)
    (label_name,) = [n for n in names if n.startswith("labels/")]
    exported = cv2.imdecode(np.frombuffer(zf.read(label_name), np.uint8), cv2.IMREAD_UNCHANGED)
    assert np.array_equal(exported, b)
    assert all(i.date_time == (1980, 1, 1, 0, 0, 0) for i in zf.infolist())
    manifest = json.loads(zf.read("manifest.json"))
    (item,) = manifest["items"]
    assert (item["label_version"], item["author"], item["reviewer"]) == (4, "analyst", "admin")
    assert item["label_sha256"] == hashlib.sha256(zf.read(label_name)).hexdigest()
    assert item["model"]["sha256"] and manifest["risk_table"]["version"] == 1
    assert zf.read("class_dict.csv").decode().startswith("name, r, g, b\nunlabeled, 0, 0, 0\n")
    coco = json.loads(zf.read("coco.json"))
    person = [a for a in coco["annotations"] if a["category_id"] == 15]
    assert person and sum(person[0]["segmentation"]["counts"]) == W * H
    assert person[0]["area"] == int((b == 15).sum())


def test_superpixels_and_model_versions(api):
    _, media_id, pred_id = upload(api)
    r = api.get(f"/api/media/{media_id}/superpixels.png", **as_("annotator"))
    assert r.status_code == 200
    rgb = cv2.cvtColor(cv2.imdecode(np.frombuffer(r.content, np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    ids = decode_ids(rgb)
    assert rgb.shape[:2] == (H, W) and 5 < len(np.unique(ids)) < 2001
    assert api.get(f"/api/media/{media_id}/superpixels.png", **as_("annotator")).content == r.content  # cached
    models = api.get("/api/models", **as_("regulator")).json()
    assert len(models) == 1 and models[0]["is_active"] and models[0]["name"] == "tiny-test"
    pred = api.get(f"/api/media/{media_id}", **as_("analyst")).json()["prediction"]
    assert pred["model_sha256"] == models[0]["sha256"]
    assert api.post(f"/api/models/{models[0]['id']}/activate", **as_("analyst")).status_code == 403
    r = api.post(f"/api/models/{models[0]['id']}/activate", **as_("admin"))
    assert r.status_code == 200 and r.json()["is_active"]
    assert api.post("/api/models/999/activate", **as_("admin")).status_code == 404
