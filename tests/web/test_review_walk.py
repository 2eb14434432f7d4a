"""A review walk: from the gallery's "Review, most uncertain first" the viewer's previous/next go through the
flight from the image the model is least sure of (the domain check's mean uncertainty)."""

from __future__ import annotations

import numpy as np

from tests.web.conftest import encode, synthetic_rgb, wait_job
from tests.web.test_browser import browser, page  # noqa: F401  (fixtures)


def _flight(http) -> tuple[int, list[int]]:
    fid = http.post("/api/flights", json={"name": "walk"}).json()["id"]
    rng = np.random.default_rng(0)
    images = [synthetic_rgb(300, 200), np.full((200, 300, 3), 128, np.uint8),
              rng.integers(0, 255, (200, 300, 3), dtype=np.uint8)]
    files = [("files", (f"{i}.png", encode(img, "PNG"), "image/png")) for i, img in enumerate(images)]
    items = http.post(f"/api/flights/{fid}/media", files=files).json()
    for item in items:
        assert wait_job(http.get, item["prediction"]["job"]["id"])["status"] == "done"
    return fid, [m["id"] for m in items]


def test_neighbours_in_uncertainty_order(http):
    _, ids = _flight(http)
    score = {i: http.get(f"/api/media/{i}").json()["prediction"]["domain"]["score"] for i in ids}
    walk = sorted(ids, key=lambda i: -score[i])
    assert len(set(score.values())) == 3
    for k, i in enumerate(walk):
        m = http.get(f"/api/media/{i}", params={"order": "uncertainty"}).json()
        assert m["prev_id"] == (walk[k - 1] if k else None) and m["next_id"] == (walk[k + 1] if k < 2 else None)
    plain = http.get(f"/api/media/{ids[1]}").json()
    assert (plain["prev_id"], plain["next_id"]) == (ids[0], ids[2])  # upload order by default


def test_the_gallery_starts_a_review_walk(page, http):  # noqa: F811
    fid, ids = _flight(http)
    score = {i: http.get(f"/api/media/{i}").json()["prediction"]["domain"]["score"] for i in ids}
    walk = sorted(ids, key=lambda i: -score[i])
    page.goto(f"/media/{ids[0]}")
    page.wait_for_selector("#viewer-app[data-ready=true]")
    assert not page.is_visible("#walk-order")  # not on a review walk: upload order
    page.goto(f"/flights/{fid}")
    page.wait_for_selector("#review-walk:not([hidden])")
    page.click("#review-walk")
    page.wait_for_url(f"**/media/{walk[0]}?order=uncertainty")
    page.wait_for_selector("#viewer-app[data-ready=true]")
    assert page.inner_text("#walk-order") == "review walk: most uncertain first"
    page.wait_for_function("() => document.getElementById('next').getAttribute('aria-disabled') === 'false'")
    page.focus("#viewport")
    page.keyboard.press("ArrowRight")
    page.wait_for_url(f"**/media/{walk[1]}?order=uncertainty*")


def test_the_walk_for_retraining_puts_media_without_class_doubts_after_it_by_doubt_about_people():
    from app.services.media import walk_ids

    grass = {"score": .2, "high_doubt": 0.0, "class_doubt": [0.3, 0.0]}
    roof = {"score": .1, "high_doubt": 0.0, "class_doubt": [0.0, 0.05]}
    people = {"score": .3, "high_doubt": 0.2, "class_doubt": [0.3, 0.0]}
    no_probs = {"score": .5, "high_doubt": None, "class_doubt": []}  # scored from the domain check alone
    scored = [(1, grass), (2, no_probs), (3, roof), (4, people), (5, None), (6, {**grass, "high_doubt": 0.01})]
    assert walk_ids(scored, "high_doubt") == [4, 6, 1, 3, 2, 5]
    assert walk_ids(scored, "uncertainty") == [2, 4, 1, 6, 3, 5]
    # people (most doubt about people), roof (the class not yet covered), 6 (next by doubt about people), 1
    assert walk_ids(scored, "balanced") == [4, 3, 6, 1, 2, 5]
