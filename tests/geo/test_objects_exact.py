"""app.geo.objects.probable_objects, which labels each observed class on bands of its pixels' rows, against the
algorithm it replaced (the whole map labelled per class, OpenCV's centroids; kept here only): the same objects,
fields and order, on the shipped model's maps of SDD val images (tests/risk/test_buffers_exact.py's) and on crafted
maps: components on the borders and corners, at odd offsets, of equal sizes (their order), random sparse specks, no
object, one pixel."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from app.geo.objects import _component, probable_objects
from app.risk.observation import OBSERVED_IDS, min_pixels
from app.risk.tables import default_table
from app.risk.taxonomy import CLASS_NAMES, NUM_CLASSES, PERSON_CLASS_ID
from tests.risk.test_buffers_exact import GSD_M, sdd_maps

TABLE = default_table()
CAR, BICYCLE = CLASS_NAMES.index("car"), CLASS_NAMES.index("bicycle")


def whole_map_objects(ids, levels, table_levels, metres_per_pixel, probs=None, person_prob=None, no_count=None):
    """The reference: probable_objects up to this change, each class's mask labelled over the whole map, OpenCV's
    centroids (the fields of each component from ``_component``, unchanged)."""
    shape = ids.shape
    out = []
    for key, cid in OBSERVED_IDS.items():
        level = int(table_levels[cid])
        mask = (ids == cid) & (levels == level)
        if not mask.any():
            continue
        n, labels, stats, centroids = cv2.connectedComponentsWithStats(mask.view(np.uint8), connectivity=8)
        for k in range(1, n):
            x, y, w, h, pixels = (int(v) for v in stats[k])
            if pixels < min_pixels(key, metres_per_pixel):
                continue
            rows, cols = np.nonzero(labels[y:y + h, x:x + w] == k)
            rows, cols = rows + y, cols + x
            obj = _component(key, cid, level, rows, cols, shape, metres_per_pixel, probs, person_prob, no_count)
            out.append(obj | {"x": round(float(centroids[k][0]) + 0.5, 2), "y": round(float(centroids[k][1]) + 0.5, 2)})
    return sorted(out, key=lambda o: -o["pixels"])


def same(ids, levels, mpp, probs=None, person=None, no_count=None) -> list[dict]:
    got = probable_objects(ids, levels, TABLE.levels, mpp, probs, person, no_count)
    want = whole_map_objects(ids, levels, TABLE.levels, mpp, probs, person, no_count)
    assert got == want
    return got


def test_the_shipped_models_maps_give_the_same_objects():
    found = 0
    for m in sdd_maps():
        probs = m["probs"]
        found += len(same(m["ids"], m["ruled"], GSD_M, probs, probs[PERSON_CLASS_ID]))
        same(m["ids"], m["ruled"], 0.2, probs, probs[PERSON_CLASS_ID] * 0.5)  # coarser: small specks count
        same(m["ids"], m["ruled"], GSD_M, None, None, "outside")
    assert found >= 10


def _blocks(h: int, w: int, spots: list[tuple[int, int, int, int, int]]) -> tuple[np.ndarray, np.ndarray]:
    """A map of class 3 (grass, level 0) with (class, y, x, height, width) blocks at their table level."""
    ids = np.full((h, w), 3, np.uint8)
    for cid, y, x, bh, bw in spots:
        ids[y:y + bh, x:x + bw] = cid
    return ids, TABLE.lut()[ids]


@pytest.mark.parametrize("y, x", [(0, 0), (0, 47), (37, 0), (37, 47), (0, 20), (37, 21), (13, 0), (13, 47)])
def test_components_on_the_borders_and_corners(y, x):
    ids, levels = _blocks(40, 50, [(PERSON_CLASS_ID, max(y - 2, 0), max(x - 2, 0), 3, 3),
                                   (CAR, (y + 17) % 37, (x + 23) % 47, 3, 2),
                                   (BICYCLE, (y + 7) % 38, (x + 5) % 48, 2, 2)])
    probs = np.random.default_rng(y * 50 + x).random((NUM_CLASSES, 10, 13)).astype(np.float32)
    assert len(same(ids, levels, 0.5, probs, probs[PERSON_CLASS_ID])) == 3  # 0.25 m2 a pixel


def test_equal_components_at_odd_offsets_keep_their_order():
    spots = [(PERSON_CLASS_ID, y, x, 2, 2) for y, x in
             [(1, 30), (2, 3), (1, 17), (3, 40), (5, 9), (6, 6), (7, 33), (9, 1), (9, 21), (11, 44)]]
    spots += [(CAR, y, x, 3, 2) for y, x in [(15, 31), (14, 7), (15, 19), (17, 3), (18, 45)]]
    for dy in range(3):
        for dx in range(3):
            ids, levels = _blocks(25, 52, [(c, y + dy, x + dx, h, w) for c, y, x, h, w in spots])
            got = same(ids, levels, 0.5)
            assert len(got) == 15 and len({o["pixels"] for o in got}) == 2


def test_random_sparse_maps_of_equal_specks(rng=np.random.default_rng(11)):
    """Many one- and two-pixel objects of each class, bands cut at every even row next to an empty one: their
    order (ties of equal size) as the whole map's."""
    for density in (0.002, 0.01, 0.05, 0.3):
        for _ in range(6):
            h, w = (int(v) for v in rng.integers(1, 140, size=2))
            ids = rng.choice(np.array([3, PERSON_CLASS_ID, CAR, BICYCLE], np.uint8), size=(h, w),
                             p=[1 - density, density / 2, density / 4, density / 4])
            levels = TABLE.lut()[ids]
            levels[rng.random((h, w)) < 0.05] = 15  # some uncertain: no objects there
            same(ids, levels, 1.0)  # 1 m2 a pixel: every speck an object


def test_diagonal_and_ring_shapes_and_uncertain_pixels():
    ids, levels = _blocks(31, 29, [])
    for i in range(11):  # an 8-connected diagonal: one component
        ids[3 + i, 5 + i], levels[3 + i, 5 + i] = PERSON_CLASS_ID, 5
    ids[20:27, 15:22], levels[20:27, 15:22] = CAR, 4
    ids[22:25, 17:20], levels[22:25, 17:20] = 3, 0  # a ring around grass: its centroid off its pixels
    ids[1:4, 20:24], levels[1:4, 20:24] = PERSON_CLASS_ID, 15  # uncertain: no object
    got = same(ids, levels, 0.2)
    assert [o["pixels"] for o in got] == [40, 11]


def test_no_object_and_one_pixel():
    ids, levels = _blocks(12, 9, [])
    assert same(ids, levels, 0.05) == []
    ids, levels = _blocks(12, 9, [(PERSON_CLASS_ID, 11, 8, 1, 1)])
    assert len(same(ids, levels, 0.25)) == 1  # 0.0625 m2: over a person's minimum
    assert same(np.zeros((0, 4), np.uint8), np.zeros((0, 4), np.uint8), 0.1) == []


def test_the_exact_centroid_is_opencvs(rng=np.random.default_rng(5)):
    """Why the centroids are the same bits: OpenCV's is its integer sum of coordinates over the pixel count."""
    for _ in range(20):
        mask = rng.random((int(rng.integers(1, 90)), int(rng.integers(1, 90)))) < 0.3
        n, labels, _, centroids = cv2.connectedComponentsWithStats(mask.view(np.uint8), connectivity=8)
        for k in range(1, n):
            rows, cols = np.nonzero(labels == k)
            assert int(cols.sum()) / len(cols) == centroids[k][0] and int(rows.sum()) / len(rows) == centroids[k][1]
