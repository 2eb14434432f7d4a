"""The review priority (issue 17) in the app: the gallery's "review priority" sort and the review walk rank an
image whose doubt sits on people above one with the same doubt on grass, above a sure one; the media JSON says
why (its parts and the regions that drive it), the gallery card shows it and the viewer zooms to a region.
Real SQLite and stored files: the predictions' probabilities are replaced by known ones."""

from __future__ import annotations

import numpy as np
import pytest

from app.risk.taxonomy import NUM_CLASSES, PERSON_CLASS_ID
from tests.web.conftest import encode, grass_prediction, synthetic_rgb, variant, wait_job
from tests.web.test_browser import browser, page  # noqa: F401  (fixtures)

GRASS, GRAVEL = 3, 4  # both level 0 in the shipped table
H, W = 200, 300
PH, PW = 50, 75  # the probabilities' grid (1/4 resolution)
DOUBT = (slice(10, 20), slice(20, 40))


def _set_probs(settings, pred_id: int, other: int | None) -> None:
    """Grass everywhere by argmax; on DOUBT 55 % grass / 45 % ``other`` (None: sure grass everywhere)."""
    p = np.zeros((NUM_CLASSES, PH, PW), np.float32)
    p[GRASS] = 1.0
    if other is not None:
        p[GRASS][DOUBT], p[other][DOUBT] = 0.55, 0.45
    grass_prediction(settings, pred_id, p, (H, W), GRASS)


def _flight(client, settings) -> tuple[int, dict[str, int]]:
    fid = client.post("/api/flights", json={"name": "Review priority"}).json()["id"]
    files = [("files", (n, encode(variant(synthetic_rgb(W, H), i)), "image/jpeg"))
             for i, n in enumerate(("sure.jpg", "grass.jpg", "people.jpg"))]
    items = client.post(f"/api/flights/{fid}/media", files=files).json()
    for item, other in zip(items, (None, GRAVEL, PERSON_CLASS_ID), strict=True):
        assert wait_job(client.get, item["prediction"]["job"]["id"])["status"] == "done"
        _set_probs(settings, item["prediction"]["id"], other)
    return fid, {m["filename"]: m["id"] for m in items}


def test_doubt_on_people_ranks_first_in_the_gallery_and_the_walk(client, settings):
    fid, ids = _flight(client, settings)
    ranked = client.get(f"/api/flights/{fid}/media", params={"sort": "uncertainty", "desc": True}).json()
    assert [m["filename"] for m in ranked] == ["people.jpg", "grass.jpg", "sure.jpg"]
    people, grass, sure = (m["review"] for m in ranked)
    assert people["uncertainty"] == pytest.approx(grass["uncertainty"], abs=1e-4)  # the same doubt, on people
    assert people["score"] > grass["score"] > sure["score"] == 0
    assert people["high_share"] == pytest.approx(200 / (PH * PW), abs=1e-4) and grass["high_share"] == 0
    assert people["flip_share"] == pytest.approx(200 / (PH * PW), abs=1e-4)  # the rule calls them people
    assert people["basis"] == "probabilities"
    box = people["regions"][0]
    assert (box["x"], box["y"], box["w"], box["h"]) == pytest.approx((20 / PW, 10 / PH, 20 / PW, 10 / PH), abs=1e-3)
    assert box["share"] == pytest.approx(1.0)
    assert people["high_doubt"] == pytest.approx(200 * 0.45 * 0.45 / (PH * PW), abs=1e-4)  # u x P(person)
    assert grass["high_doubt"] == sure["high_doubt"] == 0  # no mass on level 4-5 classes
    by_doubt = client.get(f"/api/flights/{fid}/media", params={"sort": "high_doubt", "desc": True}).json()
    assert [m["filename"] for m in by_doubt] == ["people.jpg", "sure.jpg", "grass.jpg"]  # ties in upload order
    walk = client.get(f"/api/media/{ids['grass.jpg']}", params={"order": "uncertainty"}).json()
    assert (walk["prev_id"], walk["next_id"]) == (ids["people.jpg"], ids["sure.jpg"])
    assert walk["review"] == grass
    doubt_walk = client.get(f"/api/media/{ids['sure.jpg']}", params={"order": "high_doubt"}).json()
    assert (doubt_walk["prev_id"], doubt_walk["next_id"]) == (ids["people.jpg"], ids["grass.jpg"])  # as by_doubt
    assert sum(people["class_doubt"]) == pytest.approx(people["uncertainty"], abs=1e-4)
    assert people["class_doubt"][PERSON_CLASS_ID] > 0 == people["class_doubt"][GRAVEL] < grass["class_doubt"][GRAVEL]
    # for retraining: people first (the most doubt about people), then grass for the class it adds (gravel)
    # before sure (no doubt at all), where the doubt-about-people walk has sure and grass tied in upload order
    retrain = client.get(f"/api/media/{ids['grass.jpg']}", params={"order": "balanced"}).json()
    assert (retrain["prev_id"], retrain["next_id"]) == (ids["people.jpg"], ids["sure.jpg"])


def test_the_card_shows_the_priority_and_the_viewer_zooms_to_its_region(page, client, settings):  # noqa: F811
    fid, ids = _flight(client, settings)
    page.goto(f"/flights/{fid}")
    card = page.locator(f"figure.thumb[data-media-id='{ids['people.jpg']}'] .review-score")
    card.wait_for()
    assert card.inner_text().startswith("review 0.") and "level 4-5" in card.get_attribute("title")
    assert "doubt about people/vehicles 1.08%" in card.get_attribute("title")
    # people -> sure by doubt about people (sure and grass tie at 0, upload order); people -> grass for
    # retraining (the class grass adds)
    for button, order, badge, then in (("#doubt-walk", "high_doubt", "doubt about people first", "sure.jpg"),
                                       ("#retrain-walk", "balanced",
                                        "for retraining (people and every class in turn)", "grass.jpg")):
        page.goto(f"/flights/{fid}")
        page.wait_for_selector(f"{button}:not([hidden])")
        assert page.get_attribute(button, "href") == f"/media/{ids['people.jpg']}?order={order}"
        page.click(button)
        page.wait_for_selector("#viewer-app[data-ready=true]", timeout=60_000)
        assert page.inner_text("#walk-order") == f"review walk: {badge}"
        page.wait_for_function("() => document.getElementById('next').getAttribute('aria-disabled') === 'false'")
        page.focus("#viewport")
        page.keyboard.press("ArrowRight")
        page.wait_for_url(f"**/media/{ids[then]}?order={order}*")
    page.goto(f"/flights/{fid}")
    page.wait_for_selector("#review-walk:not([hidden])")
    assert page.get_attribute("#review-walk", "href") == f"/media/{ids['people.jpg']}?order=uncertainty"
    page.click("#review-walk")
    page.wait_for_selector("#viewer-app[data-ready=true]", timeout=60_000)
    page.wait_for_selector("#review-info .review-region")
    assert "review priority" in page.inner_text("#review-info")
    fit = page.evaluate("() => window.groundrisk.viewer.view().scale")
    page.click("#review-info .review-region[data-region='0']")
    v = page.evaluate("() => { const v = window.groundrisk.viewer.view(); return [v.scale, v.tx, v.ty]; }")
    assert v[0] > 2 * fit  # zoomed onto the 80 x 40 px region
    box = page.locator("#viewport").bounding_box()
    cx, cy = (W * 30 / PW) * v[0] + v[1], (H * 15 / PH) * v[0] + v[2]  # the region's centre on screen
    assert abs(cx - box["width"] / 2) < 2 and abs(cy - box["height"] / 2) < 2
