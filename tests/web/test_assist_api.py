"""The editor's GrabCut endpoint (``POST /api/media/{id}/assist/grabcut``) on a real server with the tiny model:
a disc inside a box is cut out far better than the box itself, scribbles are obeyed, bad boxes and points are
refused with messages, and only the roles that may label may call it. Also :func:`app.maps.assist.grabcut`
on arrays, seeded by class probabilities that point at the object."""

from __future__ import annotations

import cv2
import httpx
import numpy as np
import pytest

from app.maps.assist import grabcut
from tests.web.conftest import bearer, encode, wait_job

W, H, CX, CY, R = 320, 240, 160, 120, 50
BOX = [100, 60, 221, 181]


def disc_scene(seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A grass-green noisy image with a clear red disc; (rgb, disc mask)."""
    rng = np.random.default_rng(seed)
    rgb = np.clip(np.full((H, W, 3), (60, 130, 60), np.float32) + rng.normal(0, 10, (H, W, 3)), 0, 255)
    yy, xx = np.mgrid[0:H, 0:W]
    disc = (xx - CX) ** 2 + (yy - CY) ** 2 <= R**2
    rgb[disc] = (200, 60, 60)
    return rgb.astype(np.uint8), disc


def iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / (a | b).sum())


def box_mask(box) -> np.ndarray:
    out = np.zeros((H, W), bool)
    out[box[1]:box[3], box[0]:box[2]] = True
    return out


@pytest.fixture
def disc_media(http) -> int:
    flight = http.post("/api/flights", json={"name": "assist"}).json()["id"]
    rgb, _ = disc_scene()
    (item,) = http.post(f"/api/flights/{flight}/media", files=[("files", ("disc.png", encode(rgb, "PNG"),
                                                                          "image/png"))]).json()
    assert wait_job(http.get, item["prediction"]["job"]["id"], timeout=120)["status"] == "done"
    return item["id"]


def _mask(response: httpx.Response) -> np.ndarray:
    assert response.status_code == 200, response.text
    assert response.headers["content-type"] == "image/png"
    return cv2.imdecode(np.frombuffer(response.content, np.uint8), cv2.IMREAD_UNCHANGED)


def test_grabcut_cuts_the_disc_out_of_its_box(http, disc_media):
    _, disc = disc_scene()
    r = http.post(f"/api/media/{disc_media}/assist/grabcut", json={"box": BOX})
    mask = _mask(r)
    assert mask.shape == (H, W) and set(np.unique(mask)) <= {0, 255}
    got = mask == 255
    assert int(r.headers["X-Assist-Pixels"]) == int(got.sum())
    assert r.headers["X-Assist-Seed"]  # "box", or the model's class that set the box apart
    assert not got[~box_mask(BOX)].any()  # never outside the box
    assert iou(got, disc) > 0.8 and iou(got, disc) > iou(box_mask(BOX), disc) + 0.2, (iou(got, disc), r.headers)


def test_scribbles_are_obeyed(http, disc_media):
    fg = [[x, 70] for x in range(150, 170)]  # grass above the disc, inside the box: "keep"
    bg = [[x, CY] for x in range(CX - 30, CX)]  # the disc's left half-radius: "not this"
    mask = _mask(http.post(f"/api/media/{disc_media}/assist/grabcut", json={"box": BOX, "fg": fg, "bg": bg}))
    assert all(mask[y, x] == 255 for x, y in fg)
    assert not any(mask[y, x] for x, y in bg)


@pytest.mark.parametrize(("body", "words"), [
    ({"box": [-5, 10, 100, 100]}, "not inside the image"),
    ({"box": [10, 10, 400, 100]}, "not inside the image"),
    ({"box": [100, 100, 50, 150]}, "x0 < x1"),
    ({"box": [10, 10, 12, 100]}, "at least 4 x 4"),
    ({"box": [10, 10, 100]}, "4 numbers"),
    ({"box": [0, 0, W, H]}, "covers the whole image"),
    ({"box": BOX, "fg": [[5, 5]]}, "outside the box"),
    ({"box": BOX, "bg": [[W + 3, 5]]}, "outside the image"),
    ({"box": BOX, "bg": [[1, 2, 3]]}, "[x, y]"),
    ({"box": BOX, "fg": [[150, 100]] * 5000}, "at most 4096"),
    ({"box": "x"}, "box"),
    ({}, "box"),
])
def test_bad_requests_are_refused_with_a_message(http, disc_media, body, words):
    r = http.post(f"/api/media/{disc_media}/assist/grabcut", json=body)
    assert r.status_code == 422 and words in r.text, (body, r.status_code, r.text)


def test_only_labelling_roles_may_cut(live_server, disc_media):
    url = f"/api/media/{disc_media}/assist/grabcut"
    with httpx.Client(base_url=live_server.url, timeout=60) as c:
        assert c.post(url, json={"box": BOX}).status_code == 401
        r = c.post(url, json={"box": BOX}, headers=bearer("regulator"))
        assert r.status_code == 403 and "regulator" in r.json()["detail"]
        for role in ("annotator", "admin"):
            assert c.post(url, json={"box": BOX}, headers=bearer(role)).status_code == 200, role
        assert c.post("/api/media/999999/assist/grabcut", json={"box": BOX},
                      headers=bearer("annotator")).status_code == 404


def test_model_probabilities_seed_the_cut():
    """Probabilities (1/4 resolution) that set the disc apart seed it; uninformative ones leave the plain box."""
    rgb, disc = disc_scene(1)
    probs = np.full((24, H // 4, W // 4), 0.02, np.float32)
    small = cv2.resize(disc.astype(np.uint8), (W // 4, H // 4), interpolation=cv2.INTER_AREA) > 0
    probs[8][small], probs[3][~small] = 0.9, 0.9  # "vegetation" on the disc, grass around it
    seeded = grabcut(rgb, BOX, probs)
    assert seeded.seed.startswith("model: vegetation (8)") and iou(seeded.mask, disc) > 0.9
    flat = grabcut(rgb, BOX, np.full((24, H // 4, W // 4), 1 / 24, np.float32))
    assert flat.seed == "box" and iou(flat.mask, disc) > 0.8
