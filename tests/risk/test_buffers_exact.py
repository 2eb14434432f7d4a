"""app.risk.maps.buffer_levels, which dilates each level on boxes around its pixels (grown_boxes), against the
algorithm it replaced (a distance transform of the whole map per level, kept here only): the same levels bit for
bit on the shipped model's maps of SDD val images at the orthomosaic bench's 1.79 cm/px (buffers of 112 and 56 px)
and on crafted maps: hazards on every border and corner, no hazard, a radius larger than the map, uncertain and
unlabelled pixels, scattered hazards the boxes are cut between, random maps.

:func:`sdd_maps` (the model's class ids, probabilities and levels under the shipped rule before the buffers) serves
tests/geo/test_objects_exact.py too."""

from __future__ import annotations

from functools import lru_cache

import cv2
import numpy as np
import pytest

from app.risk.buffers import DEFAULT
from app.risk.decision import UNCERTAIN_BASE, default_rule, effective_levels, tail_probabilities
from app.risk.maps import buffer_levels, drawn_levels, grown_box, grown_boxes, within
from app.risk.tables import default_table
from app.risk.taxonomy import IGNORE_INDEX
from tests.conftest import SDD, need_shared

GSD_M = 0.0179
STEMS = ("000", "003", "005")


def whole_map_buffers(risk: np.ndarray, radii: dict[int, float]) -> np.ndarray:
    """The reference: buffer_levels up to this change, every dilation a distance transform of the whole map."""
    valid = risk != IGNORE_INDEX
    out = risk.copy()
    eff = effective_levels(risk).copy()
    for level in sorted(radii, reverse=True):
        radius = int(round(radii[level]))
        if radius <= 0:
            continue
        grown = within(risk == level, radius) & valid & (eff < level)
        out[grown] = level
        eff[grown] = level
    return out


@lru_cache(maxsize=1)
def sdd_maps() -> tuple[dict, ...]:
    """Per val image of :data:`STEMS`: the shipped model's ``ids``, ``probs``, confidence (``conf``) and the levels
    under the shipped rule before the buffers (``ruled``), at 1.79 cm/px."""
    from app.imaging import decode_image
    from app.ml.segmenter import Segmenter
    from app.ml.shipped import resolve_model
    from app.prediction import plan_for
    from app.risk.scale import GroundScale

    images = need_shared(SDD) / "images"
    seg, table = Segmenter.from_path(resolve_model(), threads=1), default_table()
    scale = GroundScale(GSD_M, "flight")
    out = []
    for stem in STEMS:
        rgb = decode_image((images / f"{stem}.jpg").read_bytes(), f"{stem}.jpg")
        got = seg.predict(rgb, plan_for(seg, rgb.shape[1], rgb.shape[0], scale))
        ruled = drawn_levels(got.class_ids, table, tail_probabilities(got.probs, table), default_rule())
        out.append({"stem": stem, "ids": got.class_ids, "probs": got.probs, "conf": got.confidence, "ruled": ruled})
    return tuple(out)


def same(risk: np.ndarray, radii: dict[int, float]) -> np.ndarray:
    got, want = buffer_levels(risk, radii), whole_map_buffers(risk, radii)
    assert got.dtype == want.dtype and got.shape == want.shape
    np.testing.assert_array_equal(got, want)
    return got


def test_the_shipped_models_maps_get_the_same_buffers():
    radii = DEFAULT.radii_px(GSD_M)
    assert [round(radii[lv]) for lv in (5, 4)] == [112, 56]
    grown_any = 0
    for m in sdd_maps():
        ruled = m["ruled"]
        assert (ruled == 5).any() or (ruled == 4).any(), m["stem"]
        got = same(ruled, radii)
        grown_any += int((got != ruled).sum())
        for r5 in (1, 16, 300, 2000):  # up to a radius over the map's size
            same(ruled, {5: r5, 4: r5 / 2, 3: 3.0})
        same(ruled, {5: 112.0, 3: 40.0})  # a level with no buffer between two with one
    assert grown_any > 0
    assert max(len(grown_boxes(m["ruled"] == 5, 113)) for m in sdd_maps()) > 1  # people apart: boxes cut


def test_uncertain_values_of_the_model_get_the_same_buffers():
    ruled = sdd_maps()[0]["ruled"]
    assert ((ruled > UNCERTAIN_BASE) & (ruled < IGNORE_INDEX)).any()  # the shipped rule marks doubt
    part = ruled.copy()
    part[::7, ::5] = IGNORE_INDEX  # unlabelled pixels stay unlabelled
    same(part, DEFAULT.radii_px(GSD_M))


@pytest.mark.parametrize("y, x", [(0, 0), (0, 39), (29, 0), (29, 39), (0, 17), (29, 17), (11, 0), (11, 39)])
@pytest.mark.parametrize("radius", [1, 3, 29, 40, 100])
def test_a_hazard_on_a_border_or_corner(y, x, radius):
    risk = np.zeros((30, 40), np.uint8)
    risk[y, x] = 5
    risk[(y + 5) % 30, (x + 9) % 40] = 4
    risk[(y + 13) % 30, (x + 2) % 40] = UNCERTAIN_BASE + 3  # grows nothing, takes a buffer above it
    same(risk, {5: radius, 4: radius / 2 + 0.5, 3: 2})


def test_no_hazard_zero_radii_and_an_all_hazard_map():
    empty = np.zeros((25, 31), np.uint8)
    assert np.array_equal(same(empty, {5: 10, 4: 3}), empty)
    assert grown_box(empty == 5, 3) is None
    full = np.full((9, 7), 5, np.uint8)
    same(full, {5: 4, 4: 2})
    one = np.zeros((9, 7), np.uint8)
    one[4, 3] = 5
    same(one, {5: 0.4, 4: -1})  # rounded to 0 or below: not grown
    same(np.zeros((0, 5), np.uint8), {5: 3})


def test_random_maps(rng=np.random.default_rng(37)):
    for _ in range(40):
        h, w = rng.integers(1, 60, size=2)
        risk = rng.choice(np.array([0, 1, 2, 3, 4, 5, 13, 14, 15, IGNORE_INDEX], np.uint8), size=(h, w),
                          p=[0.5, 0.15, 0.1, 0.08, 0.04, 0.03, 0.02, 0.03, 0.02, 0.03])
        radii = {int(lv): float(rng.uniform(0, 70)) for lv in rng.choice([1, 2, 3, 4, 5], size=3, replace=False)}
        same(risk, radii)


def test_scattered_hazards_cut_into_boxes(rng=np.random.default_rng(71)):
    for _ in range(30):
        h, w = rng.integers(40, 300, size=2)
        risk = np.zeros((h, w), np.uint8)
        for level in (5, 4, 3, 14):
            n = int(rng.integers(0, 9))
            risk[rng.integers(0, h, n), rng.integers(0, w, n)] = level
        radius = int(rng.integers(1, 25))
        assert len(grown_boxes(risk == 5, radius + 1)) >= 1 or not (risk == 5).any()
        same(risk, {5: radius, 4: radius / 3, 3: 1})


def test_the_boxes_are_disjoint_and_hold_every_pixel_near_the_mask(rng=np.random.default_rng(3)):
    for _ in range(60):
        h, w = rng.integers(1, 120, size=2)
        mask = rng.random((h, w)) < rng.choice([0.0, 0.0005, 0.003, 0.05])
        grow = int(rng.integers(0, 12))
        boxes = grown_boxes(mask, grow)
        cover = np.zeros((h, w), np.int64)
        for ys, xs in boxes:
            assert 0 <= ys.start < ys.stop <= h and 0 <= xs.start < xs.stop <= w
            cover[ys, xs] += 1
        near = cv2.dilate(mask.view(np.uint8), np.ones((2 * grow + 1, 2 * grow + 1), np.uint8)) > 0
        assert cover.max(initial=0) <= 1 and (cover[near] == 1).all()
        assert (len(boxes) == 0) == (not mask.any())
        if mask.any() and grow:
            whole = grown_box(mask, grow)
            assert sum((b[0].stop - b[0].start) * (b[1].stop - b[1].start) for b in boxes) <= \
                (whole[0].stop - whole[0].start) * (whole[1].stop - whole[1].start)


def test_the_grown_box_holds_the_mask_grown_and_is_clipped():
    mask = np.zeros((20, 30), bool)
    mask[5, 7] = mask[9, 12] = True
    assert grown_box(mask, 0) == (slice(5, 10), slice(7, 13))
    assert grown_box(mask, 3) == (slice(2, 13), slice(4, 16))
    assert grown_box(mask, 6) == (slice(0, 16), slice(1, 19))
    assert grown_box(mask, 1, even=True) == (slice(4, 11), slice(6, 14))
    assert grown_box(mask, 50) == (slice(0, 20), slice(0, 30))
