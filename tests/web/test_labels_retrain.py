"""Retraining from corrections (issue 6): two accepted labels fine-tune a tiny lite0-segformer; the new model
is registered with before/after metrics, activated explicitly, and new predictions record it."""

from __future__ import annotations

import json
from dataclasses import replace

import cv2
import numpy as np
import pytest
from fastapi.testclient import TestClient

from app.cli import main
from app.main import create_app
from app.risk.render import encode_png
from tests.web.conftest import bearer, encode, make_settings, synthetic_rgb, wait_job

pytest.importorskip("torch")
W, H = 96, 64


@pytest.fixture(scope="module")
def lite0_model(tmp_path_factory):
    import torch

    from app.ml.architectures import build_model
    from app.ml.model_card import write_card
    from app.training.export import build_card, export_onnx

    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("lite0") / "lite0.onnx"
    export_onnx(build_model("lite0-segformer", 24, pretrained=False).eval(), path, H, W)
    write_card(build_card(path, "lite0-segformer", "lite0-test", "1", W, H), path)
    return path


def test_retrain_on_two_corrected_images(tmp_path, template_db, lite0_model, capsys, monkeypatch):
    settings = make_settings(tmp_path / "data", template_db, lite0_model)
    monkeypatch.setenv("GROUNDRISK_DATABASE_URL", settings.database_url)  # for the CLI below
    analyst, annotator = bearer("analyst"), bearer("annotator")
    with TestClient(create_app(replace(settings, training_data=tmp_path / "no-base-set"))) as c:
        flight = c.post("/api/flights", json={"name": "retrain"}, headers=analyst).json()["id"]
        for seed in (0, 1):
            rgb = np.roll(synthetic_rgb(W * 2, H * 2), 17 * seed, axis=0)
            (item,) = c.post(f"/api/flights/{flight}/media", headers=analyst,
                             files=[("files", (f"{seed}.png", encode(rgb, "PNG"), "image/png"))]).json()
            assert wait_job(lambda p: c.get(p, headers=analyst), item["prediction"]["job"]["id"])["status"] == "done"
            ids = np.full((H * 2, W * 2), 3, np.uint8)  # grass, with a paved band and a person
            ids[40:70, :] = 1
            ids[10:20, 10:20] = 15
            r = c.post(f"/api/media/{item['id']}/labels", data={"parent": f"prediction:{item['prediction']['id']}"},
                       files={"mask": ("m.png", encode_png(ids), "image/png")}, headers=annotator)
            assert r.status_code == 201, r.text
            c.post(f"/api/labels/{r.json()['id']}/submit", headers=annotator)
            assert c.post(f"/api/labels/{r.json()['id']}/review", json={"decision": "accept"},
                          headers=analyst).json()["status"] == "accepted"
        (base,) = c.get("/api/models", headers=analyst).json()
        assert base["is_active"] and base["architecture"] == "lite0-segformer"

    out = tmp_path / "retrain"
    code = main(["retrain", "--data-dir", str(settings.data_dir), "--data", str(tmp_path / "no-base-set"),
                 "--out", str(out), "--epochs", "2", "--batch", "2", "--crop", "48", "--threads", "1"])
    assert code == 0
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert result["activated"] is False

    with TestClient(create_app(settings)) as c:
        versions = c.get("/api/models", headers=analyst).json()
        new = next(v for v in versions if v["id"] == result["model_version"])
        assert new["source"] == "retrain" and new["parent_id"] == base["id"] and not new["is_active"]
        m = new["metrics"]["corrected"]
        assert len(m["before"]["level_iou"]) == 6 and len(m["after"]["class_iou"]) == 24
        assert m["after"]["pixels"] == m["before"]["pixels"] == 2 * (W * 2) * (H * 2)
        assert c.post(f"/api/models/{new['id']}/activate", headers=bearer("admin")).json()["is_active"]
        # (the retrain CLI ran on the shipped default, so the shipped versions are registered too)
        own = [v for v in c.get("/api/models", headers=analyst).json() if v["source"] != "shipped"]
        assert [v["is_active"] for v in own] == [False, True]
        (item,) = c.post(f"/api/flights/{flight}/media", headers=analyst,
                         files=[("files", ("new.png", encode(synthetic_rgb(W, H), "PNG"), "image/png"))]).json()
        assert wait_job(lambda p: c.get(p, headers=analyst), item["prediction"]["job"]["id"])["status"] == "done"
        pred = c.get(f"/api/media/{item['id']}", headers=analyst).json()["prediction"]
        assert pred["model_version_id"] == new["id"] and pred["model_sha256"] == new["sha256"]
        # the same as a background job from the UI: admin only, one at a time, polled
        body = {"epochs": 1}
        assert c.post("/api/models/retrain", json={**body, "data_root": "/etc"},
                      headers=bearer("admin")).status_code == 422  # a request cannot name a server path
        assert c.post("/api/models/retrain", json=body, headers=analyst).status_code == 403
        assert c.post("/api/models/retrain", json=body, headers=bearer("admin")).json()["state"] == "running"
        c.app.state.retrain_worker.join(120)
        status = c.get("/api/models/retrain", headers=analyst).json()
        assert status["state"] == "done", status
        assert len([v for v in c.get("/api/models", headers=analyst).json() if v["source"] != "shipped"]) == 3
    assert cv2.imread(str(out / "corrections" / "labels" / "1.png"), cv2.IMREAD_UNCHANGED) is not None
