"""Retraining from corrections (issue 6): two accepted labels fine-tune a tiny lite0-segformer; the new model
is registered with before/after metrics, activated explicitly, and new predictions record it."""

from __future__ import annotations

import json
from dataclasses import replace

import cv2
import pytest
from fastapi.testclient import TestClient

from app.cli import main
from app.main import create_app
from tests.conftest import SDD, need_shared
from tests.web.conftest import LITE0_H as H
from tests.web.conftest import LITE0_W as W
from tests.web.conftest import accepted_labels, bearer, encode, make_settings, synthetic_rgb, wait_job

pytestmark = pytest.mark.torch

pytest.importorskip("torch")


def test_retrain_on_two_corrected_images(tmp_path, template_db, lite0_model, capsys, monkeypatch):
    settings = make_settings(tmp_path / "data", template_db, lite0_model)
    monkeypatch.setenv("GROUNDRISK_DATABASE_URL", settings.database_url)  # for the CLI below
    analyst = bearer("analyst")
    with TestClient(create_app(settings)) as c:
        flight = accepted_labels(c)
        (base,) = c.get("/api/models", headers=analyst).json()
        assert base["is_active"] and base["architecture"] == "lite0-segformer"

    out = tmp_path / "retrain"
    code = main(["retrain", "--data-dir", str(settings.data_dir), "--data", str(tmp_path / "no-base-set"),
                 "--out", str(out), "--epochs", "2", "--batch", "2", "--crop", "48", "--threads", "1"])
    assert code == 0
    printed = capsys.readouterr()
    result = json.loads(printed.out.strip().splitlines()[-1])
    assert result["activated"] is False and "verdict: no held-out corrections" in printed.err

    settings = replace(settings, training_data=tmp_path / "no-base-set")  # the UI's retrain: accepted labels only
    with TestClient(create_app(settings)) as c:
        versions = c.get("/api/models", headers=analyst).json()
        new = next(v for v in versions if v["id"] == result["model_version"])
        assert new["source"] == "retrain" and new["parent_id"] == base["id"] and not new["is_active"]
        m = new["metrics"]["corrected"]
        assert len(m["before"]["level_iou"]) == 6 and len(m["after"]["class_iou"]) == 24
        assert m["after"]["pixels"] == m["before"]["pixels"] == 2 * (W * 2) * (H * 2)
        # two labels both train: nothing is held out, and the version says it is untested on unseen images
        assert new["metrics"]["held_out"] is None and new["metrics"]["verdict"]["status"] == "unmeasured"
        assert c.post(f"/api/models/{new['id']}/activate", headers=bearer("admin")).json()["is_active"]
        # (the retrain CLI ran on the shipped default, so the shipped versions are registered too)
        own = [v for v in c.get("/api/models", headers=analyst).json() if v["source"] != "shipped"]
        assert [v["is_active"] for v in own] == [False, True]
        (item,) = c.post(f"/api/flights/{flight}/media", headers=analyst,
                         files=[("files", ("new.png", encode(synthetic_rgb(W, H), "PNG"), "image/png"))]).json()
        assert wait_job(lambda p: c.get(p, headers=analyst), item["prediction"]["job"]["id"])["status"] == "done"
        pred = c.get(f"/api/media/{item['id']}", headers=analyst).json()["prediction"]
        assert pred["model_version_id"] == new["id"] and pred["model_sha256"] == new["sha256"]
        # the evidence report names the retrained version's lineage and that it is untested on unseen images
        rep = c.get(f"/api/flights/{flight}/report.json", params={"media": [item["id"]], "rule": "argmax"},
                    headers=analyst).json()
        (used,) = rep["models_used"]
        assert used["source"] == "retrain" and used["retrain"]["parent"] == f"{base['name']} {base['version']}"
        assert used["retrain"]["verdict"]["status"] == "unmeasured"
        html = c.get(f"/api/flights/{flight}/report.html", params={"media": [item["id"]], "rule": "argmax"},
                     headers=analyst).text
        assert 'class="warn retrain-verdict"' in html and "untested on unseen images" in html
        assert "held-out verdict: unmeasured" in html  # in the SORA sections' method too
        page = c.get("/regulator", headers=bearer("regulator")).text
        assert "retrained from lite0-test 1, held-out: unmeasured" in page
        # the same as a background job from the UI: admin only, one at a time, polled
        body = {"epochs": 1}
        assert c.post("/api/models/retrain", json={**body, "data_root": "/etc"},
                      headers=bearer("admin")).status_code == 422  # a request cannot name a server path
        assert c.post("/api/models/retrain", json=body, headers=analyst).status_code == 403
        started = c.post("/api/models/retrain", json=body, headers=bearer("admin"))
        assert started.status_code == 202 and started.json()["state"] in ("queued", "running"), started.text
        job = wait_job(lambda p: c.get(p, headers=analyst), started.json()["job"]["id"], timeout=180)
        status = c.get("/api/models/retrain", headers=analyst).json()
        assert job["status"] == status["state"] == "done", status
        assert status["model_version"] == job["result"]["model_version"]
        assert len([v for v in c.get("/api/models", headers=analyst).json() if v["source"] != "shipped"]) == 3
    assert cv2.imread(str(out / "corrections" / "labels" / "1.png"), cv2.IMREAD_UNCHANGED) is not None


def test_retrain_replays_the_base_set_at_base_per_epoch(tmp_path, template_db, lite0_model, capsys, monkeypatch):
    """With a base set of 3 SDD images and 2 corrections, 4 crops per image in batches of 2: ``--base-per-epoch 1``
    makes an epoch the corrections plus one base image's worth of crops (6 iterations), ``all`` every image (10),
    and the card records the setting; all 5 images train either way. A negative count or a word is refused with
    a message, before anything is written."""
    sdd = need_shared(SDD)
    settings = make_settings(tmp_path / "data", template_db, lite0_model)
    monkeypatch.setenv("GROUNDRISK_DATABASE_URL", settings.database_url)
    with TestClient(create_app(settings)) as c:
        accepted_labels(c)
    for m, iterations in (("1", 6), ("all", 10)):
        out = tmp_path / f"retrain-{m}"
        assert main(["retrain", "--data-dir", str(settings.data_dir), "--data", str(sdd), "--limit-base", "3",
                     "--base-per-epoch", m, "--out", str(out), "--epochs", "1", "--batch", "2", "--crop", "48",
                     "--threads", "1"]) == 0
        capsys.readouterr()
        training = json.loads((out / "retrain.json").read_text())["training"]
        expected = (iterations, 5, None if m == "all" else 1)
        assert (training["iterations"], training["train_images"], training["base_per_epoch"]) == expected
    assert main(["retrain", "--data-dir", str(settings.data_dir), "--data", str(sdd), "--base-per-epoch", "-1",
                 "--out", str(tmp_path / "refused")]) == 2
    assert "base_per_epoch must be a count" in capsys.readouterr().err and not (tmp_path / "refused").exists()
    with pytest.raises(SystemExit):
        main(["retrain", "--base-per-epoch", "some"])
    assert "'some' is neither a count nor all" in capsys.readouterr().err
