"""Issue 35 LOW: one accepted label that is all class 0 made every retrain fail with a numpy error; a retrain on
it now runs to its end (a real lite0-segformer fine-tune, one epoch)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from fastapi.testclient import TestClient

from app.cli import main
from app.main import create_app
from app.risk.render import encode_png
from tests.web.conftest import LITE0_H as H
from tests.web.conftest import LITE0_W as W
from tests.web.conftest import bearer, encode, make_settings, synthetic_rgb, wait_job

pytestmark = pytest.mark.torch

pytest.importorskip("torch")


def test_a_retrain_on_a_class_0_label_runs(tmp_path, template_db, lite0_model, capsys, monkeypatch):
    settings = make_settings(tmp_path / "data", template_db, lite0_model)
    monkeypatch.setenv("GROUNDRISK_DATABASE_URL", settings.database_url)
    analyst, annotator = bearer("analyst"), bearer("annotator")
    with TestClient(create_app(settings)) as c:
        flight = c.post("/api/flights", json={"name": "class 0"}, headers=analyst).json()["id"]
        (item,) = c.post(f"/api/flights/{flight}/media", headers=analyst, files=[
            ("files", ("z.png", encode(synthetic_rgb(W * 2, H * 2), "PNG"), "image/png"))]).json()
        assert wait_job(lambda p: c.get(p, headers=analyst), item["prediction"]["job"]["id"])["status"] == "done"
        r = c.post(f"/api/media/{item['id']}/labels", data={"parent": f"prediction:{item['prediction']['id']}"},
                   files={"mask": ("m.png", encode_png(np.zeros((H * 2, W * 2), np.uint8)), "image/png")},
                   headers=annotator)
        assert r.status_code == 201, r.text
        c.post(f"/api/labels/{r.json()['id']}/submit", headers=annotator)
        assert c.post(f"/api/labels/{r.json()['id']}/review", json={"decision": "accept"},
                      headers=analyst).json()["status"] == "accepted"
    code = main(["retrain", "--data-dir", str(settings.data_dir), "--data", str(tmp_path / "no-base-set"),
                 "--out", str(tmp_path / "retrain"), "--epochs", "1", "--batch", "2", "--crop", "48",
                 "--threads", "1"])
    printed = capsys.readouterr()
    assert code == 0, printed.err[-2000:]
    assert json.loads(printed.out.strip().splitlines()[-1])["model_version"]
