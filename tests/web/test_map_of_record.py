"""An accepted correction becomes the map of record of its image: the class and risk layers, the readout data,
the level shares, the landing zones and the report come from it (filled in by the prediction where the label
left pixels unlabelled), with its provenance; the model's prediction stays one parameter away."""

from __future__ import annotations

import io

import numpy as np
from PIL import Image

from app.risk.render import encode_png
from app.risk.taxonomy import IGNORE_INDEX, PERSON_CLASS_ID
from tests.web.conftest import bearer, encode, synthetic_rgb, wait_job
from tests.web.test_browser import browser, page  # noqa: F401  (fixtures)

GRASS = 3


def _png(c, url) -> np.ndarray:
    r = c.get(url, headers=bearer("analyst"))
    assert r.status_code == 200, r.text
    return np.asarray(Image.open(io.BytesIO(r.content)))


def _accepted(c) -> tuple[int, int, np.ndarray]:
    fid = c.post("/api/flights", json={"name": "record"}, headers=bearer("analyst")).json()["id"]
    (item,) = c.post(f"/api/flights/{fid}/media", headers=bearer("analyst"),
                     files=[("files", ("r.png", encode(synthetic_rgb(300, 200), "PNG"), "image/png"))]).json()
    wait_job(lambda p: c.get(p, headers=bearer("analyst")), item["prediction"]["job"]["id"])
    mid, pid = item["id"], item["prediction"]["id"]
    ids = np.full((200, 300), GRASS, np.uint8)
    ids[50:100, 100:160] = PERSON_CLASS_ID  # the annotator marks a person the model did not see
    ids[:, :40] = IGNORE_INDEX  # and leaves a strip unlabelled: the prediction fills it
    label = c.post(f"/api/media/{mid}/labels", data={"parent": f"prediction:{pid}"}, headers=bearer("annotator"),
                   files={"mask": ("m.png", encode_png(ids), "image/png")}).json()
    c.post(f"/api/labels/{label['id']}/submit", headers=bearer("annotator"))
    r = c.post(f"/api/labels/{label['id']}/review", json={"decision": "accept"}, headers=bearer("analyst"))
    assert r.status_code == 200, r.text
    return fid, mid, ids


def test_layers_shares_zones_and_report_follow_the_accepted_label(client):
    fid, mid, ids = _accepted(client)
    record = _png(client, f"/api/media/{mid}/data/classes.png")
    prediction = _png(client, f"/api/media/{mid}/data/classes.png?source=prediction")
    assert (record[:, 40:] == ids[:, 40:]).all()  # the label where it says something
    assert (record[:, :40] == prediction[:, :40]).all()  # the prediction where it left pixels unlabelled
    assert not (record == prediction).all()
    risk = _png(client, f"/api/media/{mid}/data/risk.png?buffers=none")
    assert (risk[50:100, 100:160] == 5).all()
    media = client.get(f"/api/media/{mid}").json()["risk_rule"]
    assert media["record"]["source"] == "label" and media["record"]["reviewer"] == "analyst"
    assert "accepted correction v1 by annotator, reviewed by analyst" in media["record"]["summary"]
    assert media["level_shares"][5] > 0.04 and media["person_share"] > 0.04
    model = client.get(f"/api/media/{mid}?source=prediction").json()["risk_rule"]
    assert model["record"]["source"] == "prediction" and model["level_shares"] != media["level_shares"]
    zones = client.get(f"/api/media/{mid}/landing-zones?radius_px=10").json()["landing_zones"]
    for z in zones:  # no zone on the person the annotator marked
        assert not (100 - 10 <= z["x"] <= 160 + 10 and 50 - 10 <= z["y"] <= 100 + 10)
    rep = client.get(f"/api/flights/{fid}/report.json").json()
    item = rep["media"][0]
    assert item["record"]["source"] == "label" and item["max_level"] == 5
    html = client.get(f"/api/flights/{fid}/report.html").text
    assert "Map of record: accepted correction v1 by annotator, reviewed by analyst" in html


def test_the_viewer_shows_the_map_of_record_and_the_prediction_one_click_away(page, client):  # noqa: F811
    _, mid, _ = _accepted(client)
    page.goto(f"/media/{mid}")
    page.wait_for_selector("#viewer-app[data-ready=true]")
    page.wait_for_selector("#shares-record:has-text('accepted correction v1 by annotator')")
    page.wait_for_selector("#layer-risk[data-loaded-url*='source=record']", state="attached")
    page.select_option("#source-select", "prediction")
    page.wait_for_url("**source=prediction**")
    page.wait_for_selector("#shares-record:has-text('prediction')")
    page.wait_for_selector("#layer-risk[data-loaded-url*='source=prediction']", state="attached")
