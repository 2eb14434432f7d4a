"""The gallery's and the report's per-image level shares are under the decision rule the risk layer draws with
(from the stored probabilities; argmax where none are stored, said so), and an accepted label, the map of
record, still comes first. Real SQLite, real stored files: a prediction whose argmax calls everything grass
but whose probabilities give people 10 % somewhere."""

from __future__ import annotations

import numpy as np
import pytest

from app.maps import layers
from app.risk.taxonomy import NUM_CLASSES, PERSON_CLASS_ID
from tests.web.conftest import encode, grass_prediction, synthetic_rgb, variant, wait_job
from tests.web.test_browser import browser, page  # noqa: F401  (fixtures)
from tests.web.test_map_of_record import _accepted

GRASS = 3  # level 0 in the shipped table
H, W = 200, 300
PH, PW = 50, 75  # the probabilities' grid (1/4 resolution)
PEOPLE = (slice(10, 20), slice(20, 40))  # 200 of 3750 cells: 5.3 %


def _upload(client, fid: int, names: list[str]) -> list[dict]:
    files = [("files", (n, encode(variant(synthetic_rgb(W, H), i)), "image/jpeg")) for i, n in enumerate(names)]
    items = client.post(f"/api/flights/{fid}/media", files=files).json()
    for item in items:
        assert wait_job(client.get, item["prediction"]["job"]["id"])["status"] == "done"
    return items


def _argmax_says_grass(settings, pred_id: int, *, people: bool, probs: bool = True) -> None:
    """Replace a finished prediction's stored maps: grass everywhere by argmax; the probabilities (when
    ``probs``) 90 % grass / 10 % person on PEOPLE (``people``), else all grass."""
    p = np.zeros((NUM_CLASSES, PH, PW), np.float32)
    p[GRASS] = 1.0
    if people:
        p[GRASS][PEOPLE], p[PERSON_CLASS_ID][PEOPLE] = 0.9, 0.1
    grass_prediction(settings, pred_id, p if probs else None, (H, W), GRASS)


def _flight(client, settings) -> tuple[int, dict[str, int]]:
    fid = client.post("/api/flights", json={"name": "Rule shares"}).json()["id"]
    items = _upload(client, fid, ["people.jpg", "plain.jpg", "old.jpg"])
    _argmax_says_grass(settings, items[0]["prediction"]["id"], people=True)
    _argmax_says_grass(settings, items[1]["prediction"]["id"], people=False)
    _argmax_says_grass(settings, items[2]["prediction"]["id"], people=True, probs=False)  # before probabilities
    return fid, {m["filename"]: m["id"] for m in items}


def test_gallery_shares_max_level_and_person_sort_are_under_the_rule(client, settings):
    fid, ids = _flight(client, settings)
    by_name = {m["filename"]: m for m in client.get(f"/api/flights/{fid}/media").json()}
    people, plain, old = by_name["people.jpg"]["risk"], by_name["plain.jpg"]["risk"], by_name["old.jpg"]["risk"]
    assert client.get(f"/api/media/{ids['people.jpg']}").json()["risk"]["max_level"] == 0  # argmax: all grass
    assert people["rule"].startswith("conservative v") and people["record"]["source"] == "prediction"
    assert people["rule_name"] == people["rule"].split(":")[0] and old["rule_name"] == old["rule"]
    assert people["max_level"] == 5  # uncertain cells count at the level they are treated as
    assert people["level_shares"][5] == 0  # ... but they are not painted as people (issue 33)
    assert abs(people["uncertain_shares"][5] - 200 / (PH * PW)) < 1e-3  # the viewer's map: upsampled cells
    assert abs(sum(people["level_shares"]) + people["uncertain_share"] - 1) < 1e-6
    assert people["person_share"] == 0  # an uncertain cell is not a person
    assert plain["max_level"] == 0 and plain["person_share"] == 0 and plain["rule"] == people["rule"]
    assert plain["uncertain_share"] == 0
    assert old["rule"] == "argmax (no probabilities stored)" and old["max_level"] == 0  # said so, not hidden
    listed = client.get(f"/api/flights/{fid}/media", params={"min_level": 5}).json()
    assert [m["filename"] for m in listed] == ["people.jpg"]
    ranked = client.get(f"/api/flights/{fid}/media", params={"sort": "max_level", "desc": True}).json()
    assert ranked[0]["filename"] == "people.jpg"


def test_gallery_decodes_each_probability_file_once(client, settings):
    fid, _ = _flight(client, settings)
    client.get(f"/api/flights/{fid}/media")
    before = layers.probs_review.cache_info(), layers._key_shares.cache_info()
    client.get(f"/api/flights/{fid}/media")
    client.get(f"/api/flights/{fid}/media", params={"sort": "person_share"})
    after = layers.probs_review.cache_info(), layers._key_shares.cache_info()
    # 2 images with probabilities x 2 listings (review priority); 3 maps x 2 listings (the viewer's shares): all
    # from the first listing's decode
    assert after[0].misses == before[0].misses and after[0].hits == before[0].hits + 4
    assert after[1].misses == before[1].misses and after[1].hits == before[1].hits + 6


def test_report_shares_are_under_the_rule_and_say_so(client, settings):
    fid, ids = _flight(client, settings)
    rep = {m["filename"]: m for m in client.get(f"/api/flights/{fid}/report.json").json()["media"]}
    people, old = rep["people.jpg"], rep["old.jpg"]
    assert people["max_level"] == 5 and people["level_shares"][5]["share"] == 0 and people["uncertain_share"] > 0.04
    assert people["shares_rule"].startswith("conservative v")
    raised = {m["filename"]: m for m in client.get(f"/api/flights/{fid}/report.json",
                                                   params={"rule": "raised"}).json()["media"]}["people.jpg"]
    assert raised["level_shares"][5]["share"] > 0.04 and raised["uncertain_share"] == 0  # today's, for comparison
    assert old["max_level"] == 0 and old["shares_rule"] == "argmax (no probabilities stored)"
    argmax = client.get(f"/api/flights/{fid}/report.json", params={"rule": "argmax"}).json()["media"][0]
    assert argmax["max_level"] == 0 and argmax["shares_rule"].startswith("argmax v")
    html = client.get(f"/api/flights/{fid}/report.html").text
    assert "Level shares under conservative v" in html and "Level shares under argmax (no probabilities stored)" in html


def test_an_accepted_label_still_gives_the_gallery_shares(client):
    fid, mid, ids = _accepted(client, certify=True)  # every pixel checked: the label's classes, no rule
    (item,) = client.get(f"/api/flights/{fid}/media").json()
    risk = item["risk"]
    assert risk["record"]["source"] == "label" and risk["rule"] == layers.LABEL_RULE
    assert risk["max_level"] == 5 and abs(risk["person_share"] - (50 * 60) / (H * W)) < 1e-6
    assert risk["level_shares"][5] >= risk["person_share"]


def test_the_gallery_shows_which_rule_its_shares_are_under(page, client, settings):  # noqa: F811
    fid, _ = _flight(client, settings)
    page.goto(f"/flights/{fid}")
    page.wait_for_selector("figure.thumb .shares-rule:has-text('conservative v')")
    page.wait_for_selector("figure.thumb .shares-rule:has-text('argmax (no probabilities stored)')")
    rules = page.text_content("#gallery-rule")
    assert rules.startswith("level shares under ") and "(2)" in rules and "(1)" in rules


def test_viewer_report_and_risk_data_give_the_same_shares_for_the_same_map(client, settings):
    """One definition per figure (issue 33): the viewer's shares, the report's and a count of the drawn risk-data
    PNG agree for the same map (rule and buffers), uncertain share included; the people class share is the
    classes', apart from the level-5 share."""
    import io

    from PIL import Image

    fid, ids = _flight(client, settings)
    mid = ids["people.jpg"]
    viewer = client.get(f"/api/media/{mid}").json()["risk_rule"]
    gallery = {m["id"]: m for m in client.get(f"/api/flights/{fid}/media").json()}[mid]["risk"]
    for key in ("level_shares", "uncertain_shares", "person_share", "max_level", "rule"):  # the same figure
        assert gallery[key] == viewer[key], key
    report = {m["id"]: m for m in client.get(f"/api/flights/{fid}/report.json").json()["media"]}[mid]
    assert [s["share"] for s in report["level_shares"]] == pytest.approx(viewer["level_shares"], abs=1e-9)
    assert report["uncertain_share"] == pytest.approx(viewer["uncertain_share"], abs=1e-9)
    assert report["max_level"] == viewer["max_level"] == 5 and report["person_share"] == viewer["person_share"]
    png = client.get(f"/api/media/{mid}/data/risk.png", params={"size": 1024})
    levels = np.asarray(Image.open(io.BytesIO(png.content)))
    counts = np.bincount(levels.ravel(), minlength=256) / levels.size
    assert counts[:6] == pytest.approx(viewer["level_shares"], abs=1e-9)
    assert counts[11:16].sum() == pytest.approx(viewer["uncertain_share"], abs=1e-9)
