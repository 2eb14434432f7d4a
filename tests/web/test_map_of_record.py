"""An accepted correction becomes the map of record of its image: the class and risk layers, the readout data,
the level shares, the landing zones and the report come from it (filled in by the prediction where the label
left pixels unlabelled), with its provenance; the model's prediction stays one parameter away."""

from __future__ import annotations

import io

import numpy as np
from PIL import Image

from app.risk.decision import default_rule
from app.risk.render import encode_png
from app.risk.tables import default_table
from app.risk.taxonomy import IGNORE_INDEX, PERSON_CLASS_ID
from tests.web.conftest import bearer, encode, synthetic_rgb, wait_job
from tests.web.test_browser import browser, page  # noqa: F401  (fixtures)

GRASS = 3


def _png(c, url) -> np.ndarray:
    r = c.get(url, headers=bearer("analyst"))
    assert r.status_code == 200, r.text
    return np.asarray(Image.open(io.BytesIO(r.content)))


def _accepted(c, certify: bool = False) -> tuple[int, int, np.ndarray]:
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
    r = c.post(f"/api/labels/{label['id']}/review", json={"decision": "accept", "certify": certify},
               headers=bearer("analyst"))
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


def _label(c, mid: int, parent: str, ids: np.ndarray) -> int:
    label = c.post(f"/api/media/{mid}/labels", data={"parent": parent}, headers=bearer("annotator"),
                   files={"mask": ("m.png", encode_png(ids), "image/png")}).json()
    assert c.post(f"/api/labels/{label['id']}/submit", headers=bearer("annotator")).status_code == 200
    return label["id"]


def test_an_accepted_label_keeps_the_rule_where_nobody_changed_the_prediction(client):
    """The issue's case: an annotator changes a few % of an image; once accepted, the pixels nobody touched keep
    the model's probabilities under the rule (the uncertain and raised ones included); only a reviewer who
    certifies every pixel makes the whole label the record."""
    c = client
    fid = c.post("/api/flights", json={"name": "partial"}, headers=bearer("analyst")).json()["id"]
    (item,) = c.post(f"/api/flights/{fid}/media", headers=bearer("analyst"),
                     files=[("files", ("p.png", encode(synthetic_rgb(300, 200), "PNG"), "image/png"))]).json()
    wait_job(lambda p: c.get(p, headers=bearer("analyst")), item["prediction"]["job"]["id"])
    mid, pid = item["id"], item["prediction"]["id"]
    before = _png(c, f"/api/media/{mid}/data/risk.png?buffers=none")
    argmax = _png(c, f"/api/media/{mid}/data/risk.png?buffers=none&rule=argmax")
    ruled = before != argmax
    assert ruled.any()  # the rule decides some pixels of the model's map (the case needs them)
    ids = _png(c, f"/api/media/{mid}/data/classes.png?source=prediction").copy()
    changed = np.zeros(ids.shape, bool)
    changed[10:40, 10:60] = True  # 5 % of the image, where the annotator paints grass
    ids[changed] = GRASS
    first = _label(c, mid, f"prediction:{pid}", ids)
    r = c.post(f"/api/labels/{first}/review", json={"decision": "accept"}, headers=bearer("analyst"))
    assert r.status_code == 200 and r.json()["certified"] is False
    after = _png(c, f"/api/media/{mid}/data/risk.png?buffers=none")
    touched = changed & (_png(c, f"/api/media/{mid}/data/classes.png?source=prediction") != GRASS)
    assert np.array_equal(after[~touched], before[~touched])  # nobody checked them: the rule still decides
    assert (after[changed] == 0).all()  # the reviewed grass, as the annotator painted it
    assert (ruled & ~touched).any() and (after[ruled & ~touched] != argmax[ruled & ~touched]).any()
    record = c.get(f"/api/media/{mid}?buffers=none").json()["risk_rule"]
    assert record["record"]["certified"] is False and "changed pixels" in record["record"]["summary"]
    elsewhere = f"elsewhere {default_rule().short()}"  # the shipped rule
    assert record["rule"].startswith(f"accepted label where it changed the prediction; {elsewhere}")
    gallery = {m["id"]: m for m in c.get(f"/api/flights/{fid}/media", headers=bearer("analyst")).json()}
    assert gallery[mid]["risk"]["level_shares"] == record["level_shares"]  # one definition, unbuffered shares
    ids[150:160, 250:290] = 20  # a version must change a pixel (issue 38): a block of a class the model missed
    second = _label(c, mid, f"label:{first}", ids)
    r = c.post(f"/api/labels/{second}/review", json={"decision": "accept", "certify": True},
               headers=bearer("analyst"))
    assert r.status_code == 200 and r.json()["certified"] is True
    certified = _png(c, f"/api/media/{mid}/data/risk.png?buffers=none")
    assert np.array_equal(certified, default_table().lut()[ids])  # every pixel checked: all of the label is record
    ids[150:160, 250:290] = 21
    reject = _label(c, mid, f"label:{second}", ids)
    r = c.post(f"/api/labels/{reject}/review", json={"decision": "reject", "comment": "no", "certify": True},
               headers=bearer("analyst"))
    assert r.status_code == 422 and "certif" in r.json()["detail"]
