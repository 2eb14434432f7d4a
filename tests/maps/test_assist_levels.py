"""Issue 35 (6): the assisted tools work on a bounded working size. GrabCut and superpixels on a large image
read a stored preview level (at most :data:`app.maps.assist.MAX_SIDE` px on the long side), never the
full-size image: with the full-size original spoilt after upload they still cut the object and segment
the image. Real files in a real store, real OpenCV."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from app import models
from app.maps import assist, superpixels
from app.maps.previews import make_previews
from app.ml.processing import fit_longest
from app.ml.superpixels import MAX_IDS
from app.risk.render import encode_jpeg
from app.storage import Storage

W, H, CX, CY, R = 4800, 3200, 2400, 1600, 600
BOX = [CX - 700, CY - 700, CX + 700, CY + 700]


@pytest.fixture(scope="module")
def large(tmp_path_factory) -> tuple[Storage, models.Media, np.ndarray]:
    """A 15 Mpx JPEG (a red disc on noisy grass) stored with its previews, then its full-size bytes spoilt."""
    storage = Storage(tmp_path_factory.mktemp("store"))
    rng = np.random.default_rng(0)
    tile = np.clip(np.array((60, 130, 60)) + rng.normal(0, 10, (400, 400, 3)), 0, 255).astype(np.uint8)
    rgb = np.tile(tile, (H // 400, W // 400, 1))
    yy, xx = np.ogrid[0:H, 0:W]
    disc = (xx - CX) ** 2 + (yy - CY) ** 2 <= R**2
    rgb[disc] = (200, 60, 60)
    sha = storage.put("image", encode_jpeg(rgb, 90), ext=".jpg")
    sizes = make_previews(storage, sha, rgb, "image/jpeg")
    storage.path("image", sha, ".jpg").write_bytes(b"\xff\xd8 not decoded again")
    media = models.Media(filename="large.jpg", mime="image/jpeg", width=W, height=H, sha256=sha, preview_sizes=sizes)
    return storage, media, disc


def test_the_level_a_cut_reads_is_bounded():
    small = assist.check_request(W, H, [100, 100, 180, 180])
    assert assist.level_side(W, H, small) == assist.MAX_SIDE == 2048  # the box wants more: the bound holds
    whole = assist.check_request(W, H, [0, 0, W, H - 400])
    assert assist.level_side(W, H, whole) == assist.WORK_SIDE  # the box spans the image: its working size
    tiny_image = assist.check_request(300, 200, [100, 50, 200, 150])
    assert assist.level_side(300, 200, tiny_image) == 300  # never above the image's own size


def test_grabcut_on_a_large_image_reads_a_preview_not_the_full_image(large):
    storage, media, disc = large
    png, cut = assist.cut_png(storage, media, None, BOX)
    mask = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_UNCHANGED) == 255
    assert mask.shape == (H, W) and not mask[:, :BOX[0]].any()  # full resolution, inside the box only
    assert float((mask & disc).sum() / (mask | disc).sum()) > 0.9


def test_superpixels_of_a_large_image_read_a_preview(large):
    storage, media, _ = large
    ids = cv2.imdecode(np.frombuffer(superpixels.png(storage, media), np.uint8), cv2.IMREAD_COLOR)
    assert ids.shape[:2] == fit_longest(W, H, superpixels.MAX_SIDE)[::-1]  # the working size
    labels = ids[:, :, 2].astype(int) + 256 * ids[:, :, 1].astype(int)  # BGR: R + 256 G
    assert 100 < len(np.unique(labels)) < MAX_IDS
