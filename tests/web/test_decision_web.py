"""The server draws risk layers under the decision rule from the probabilities each prediction stores."""

from __future__ import annotations

import io

import numpy as np
import pytest
from PIL import Image

from app.risk.decision import effective_levels, uncertain_mask
from app.risk.maps import within
from app.risk.tables import default_table
from tests.web.conftest import encode, synthetic_rgb, wait_job
from tests.web.test_browser import browser, page  # noqa: F401  (fixtures)


def _png(client, url: str) -> np.ndarray:
    r = client.get(url)
    assert r.status_code == 200, r.text
    return np.asarray(Image.open(io.BytesIO(r.content)))


def _upload(client) -> dict:
    fid = client.post("/api/flights", json={"name": "Rule flight"}).json()["id"]
    item = client.post(f"/api/flights/{fid}/media",
                       files=[("files", ("a.jpg", encode(synthetic_rgb(300, 200)), "image/jpeg"))]).json()[0]
    assert wait_job(client.get, item["prediction"]["job"]["id"])["status"] == "done"
    return item


def test_risk_data_under_argmax_and_the_conservative_rule(client):
    mid = _upload(client)["id"]
    ids = _png(client, f"/api/media/{mid}/data/classes.png")
    argmax = _png(client, f"/api/media/{mid}/data/risk.png?rule=argmax&buffers=none")
    assert np.array_equal(argmax, default_table().lut()[ids])  # argmax is the table applied to the classes
    cautious = _png(client, f"/api/media/{mid}/data/risk.png?buffers=none")  # the shipped conservative rule
    assert (effective_levels(cautious) >= argmax).all() and (effective_levels(cautious) > argmax).any()
    assert uncertain_mask(cautious).any()  # what the rule would raise is marked uncertain (issue 33) ...
    raised = _png(client, f"/api/media/{mid}/data/risk.png?rule=raised&buffers=none")
    assert np.array_equal(effective_levels(cautious), raised)  # ... and treated as the level the old rule gave
    grown = _png(client, f"/api/media/{mid}/data/risk.png?rule=raised")  # the rule, then the safety buffers
    assert (grown >= raised).all() and (grown > raised).any()
    buffered = _png(client, f"/api/media/{mid}/data/risk.png")  # default: the rule, then the safety buffers
    assert (effective_levels(buffered) >= effective_levels(cautious)).all()
    probable = (cautious == 4) | (cautious == 5)
    assert not (buffered != cautious)[~within(probable, 16)].any()  # buffers grow from probable hazards only
    layer_a = _png(client, f"/api/media/{mid}/layers/risk.png?rule=argmax")
    layer_c = _png(client, f"/api/media/{mid}/layers/risk.png?rule=conservative")
    assert not np.array_equal(layer_a, layer_c)
    assert client.get(f"/api/media/{mid}/layers/risk.png?rule=bold").status_code == 422


def test_viewer_switches_the_decision_rule(page, client):  # noqa: F811
    mid = _upload(client)["id"]
    page.goto(f"/media/{mid}")
    page.wait_for_selector("#viewer-app[data-ready=true]")
    page.wait_for_selector("#shares-rule:has-text('conservative')")
    page.select_option("#rule-select", "argmax")
    page.wait_for_url("**rule=argmax**")
    page.wait_for_selector("#shares-rule:has-text('argmax')")
    page.wait_for_selector("#layer-risk[data-loaded-url*='rule=argmax']", state="attached")


def test_gallery_sorts_by_model_uncertainty(client):
    fid = client.post("/api/flights", json={"name": "Queue"}).json()["id"]
    files = [("files", (f"{i}.jpg", encode(img), "image/jpeg"))
             for i, img in enumerate([synthetic_rgb(300, 200), np.full((200, 300, 3), 128, np.uint8)])]
    for item in client.post(f"/api/flights/{fid}/media", files=files).json():
        assert wait_job(client.get, item["prediction"]["job"]["id"])["status"] == "done"
    items = client.get(f"/api/flights/{fid}/media", params={"sort": "uncertainty", "desc": True}).json()
    scores = [m["prediction"]["domain"]["score"] for m in items]
    assert scores == sorted(scores, reverse=True) and len(set(scores)) == 2


def test_media_detail_gives_the_shares_of_the_map_it_draws(client):
    mid = _upload(client)["id"]
    argmax = client.get(f"/api/media/{mid}", params={"rule": "argmax", "buffers": "none"}).json()
    assert argmax["risk_rule"]["rule"].startswith("argmax")
    assert np.allclose(argmax["risk_rule"]["level_shares"], argmax["risk"]["level_shares"], atol=1e-6)
    cautious = client.get(f"/api/media/{mid}").json()["risk_rule"]
    assert cautious["rule"].startswith("conservative")
    assert sum(cautious["level_shares"][4:]) + sum(cautious["uncertain_shares"][4:]) > \
        sum(argmax["risk_rule"]["level_shares"][4:])
    levels = _png(client, f"/api/media/{mid}/data/risk.png")
    assert np.allclose(cautious["level_shares"], np.bincount(levels.ravel(), minlength=6)[:6] / levels.size)


def test_safety_buffers_in_metres_where_the_scale_is_known(client):
    fid = client.post("/api/flights", json={"name": "scaled", "altitude_m": 30, "sensor_width_mm": 13.2,
                                            "focal_length_mm": 8.8}).json()["id"]  # 0.15 m/px at 300 px wide
    (item,) = client.post(f"/api/flights/{fid}/media",
                          files=[("files", ("s.jpg", encode(synthetic_rgb(300, 200)), "image/jpeg"))]).json()
    assert wait_job(client.get, item["prediction"]["job"]["id"])["status"] == "done"
    media = client.get(f"/api/media/{item['id']}").json()
    buffers = media["risk_rule"]["buffers"]
    assert buffers["radii_px"] == {"5": pytest.approx(2 / 0.15, abs=0.01), "4": pytest.approx(1 / 0.15, abs=0.01)}
    assert buffers["summary"].startswith("safety buffers: people 2 m (13 px), very high 1 m (7 px)")
    none = client.get(f"/api/media/{item['id']}?buffers=none").json()["risk_rule"]
    assert none["buffers"]["summary"] == "no safety buffers"
    high = lambda shares: shares[4] + shares[5]  # noqa: E731
    assert high(media["risk_rule"]["level_shares"]) >= high(none["level_shares"])
    zones = client.get(f"/api/media/{item['id']}/landing-zones").json()
    assert zones["buffers"]["name"] == "default" and zones["buffers"]["radii_px"]["5"] == pytest.approx(13.33, 0.01)
    unscaled = _upload(client)
    summary = client.get(f"/api/media/{unscaled['id']}").json()["risk_rule"]["buffers"]["summary"]
    assert summary == "safety buffers (no ground scale, in pixels): people 16 px, very high 8 px"
