"""app.ml.segmenter.upsample_argmax against the full algorithm it replaced (every logit plane upsampled, the first
maximum, the exact softmax): the same class ids bit for bit, on a real model's logits of an SDD image and on crafted
ties, borders and sizes; a confidence that is a lower bound of the exact one, within the bound pinned here."""

from __future__ import annotations

from fractions import Fraction

import cv2
import numpy as np
import pytest

import app.ml.segmenter as segmenter
from app.ml.segmenter import _fma32, upsample_argmax
from app.risk.render import quantize_confidence
from app.risk.taxonomy import NUM_CLASSES
from tests.conftest import SDD, need_shared


def full_upsample(logits: np.ndarray, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """The reference: what upsample_argmax computed up to e05d37d, on whole planes. Every plane upsampled with
    OpenCV's bilinear resize, the running maximum replaced where a later class is strictly higher (the first
    maximum); the confidence the exact softmax of the chosen class, ``1 / sum exp(plane - best)``."""
    planes = [cv2.resize(np.ascontiguousarray(p), (width, height), interpolation=cv2.INTER_LINEAR)
              .reshape(height, width) for p in logits]
    best, ids = planes[0].copy(), np.zeros((height, width), np.uint8)
    for k, plane in enumerate(planes[1:], 1):
        ids[plane > best] = k
        np.maximum(best, plane, out=best)
    total = np.zeros_like(best)
    for plane in planes:
        total += np.exp(plane - best)
    return ids, 1 / total


def _same_ids(logits: np.ndarray, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """Run both; assert identical ids and a confidence never above the exact one; return both confidences."""
    ids, conf = upsample_argmax(logits, width, height)
    ref_ids, ref_conf = full_upsample(logits, width, height)
    assert ids.shape == (height, width) and ids.dtype == np.uint8 and conf.dtype == np.float32
    np.testing.assert_array_equal(ids, ref_ids)
    assert (conf <= ref_conf * (1 + 1e-5) + 1e-7).all(), float((conf - ref_conf).max())
    assert (conf > 0).all() and (conf <= 1).all()
    return conf, ref_conf


@pytest.fixture(scope="module")
def sdd_logits() -> np.ndarray:
    """The shipped model's logits (temperature applied, as predict does) of SDD val 000.jpg at the photo plan."""
    from app.imaging import decode_image
    from app.ml.segmenter import Segmenter
    from app.ml.shipped import resolve_model

    path = need_shared(SDD) / "images" / "000.jpg"
    seg = Segmenter.from_path(resolve_model(), threads=1)
    rgb = decode_image(path.read_bytes(), path.name)
    assert rgb.shape == (1000, 1500, 3)
    return seg.logits(rgb) / np.float32(seg.temperature)


def test_real_logits_give_the_same_ids_and_a_bounded_confidence(sdd_logits):
    conf, ref_conf = _same_ids(sdd_logits, 1500, 1000)
    steps = np.abs(quantize_confidence(conf).astype(int) - quantize_confidence(ref_conf))
    assert (quantize_confidence(conf) <= quantize_confidence(ref_conf)).all()  # never more confident, in 8 bits
    # docs/bench/photo.md: on the 40 val images mean 1.63 steps, 99 % within 20, max 106; this image's figures
    assert steps.mean() < 1.5 and np.percentile(steps, 99) <= 25 and steps.max() <= 110
    assert (steps == 0).mean() > 0.5


def test_real_logits_through_the_exact_path_everywhere(sdd_logits, monkeypatch):
    # an infinite margin makes every cell a boundary cell with every class a candidate: OpenCV's interpolation
    # repeated at every pixel (ids bit for bit) and the exact softmax (no class left to bound); small chunks
    monkeypatch.setattr(segmenter, "TIE_TOLERANCE", np.inf)
    monkeypatch.setattr(segmenter, "CELL_CHUNK", 50_000)
    crop = np.ascontiguousarray(sdd_logits[:, 40:70, 60:100])
    conf, ref_conf = _same_ids(crop, 313, 234)
    np.testing.assert_allclose(conf, ref_conf, rtol=1e-5)


@pytest.mark.parametrize("shape, size", [
    ((NUM_CLASSES, 128, 192), (1500, 1000)),  # the photo: 7.8125 px per cell
    ((NUM_CLASSES, 10, 12), (36, 30)),  # x3: source positions fall exactly on logit cells
    ((NUM_CLASSES, 16, 20), (80, 64)),  # x4
    ((7, 9, 11), (11, 9)),  # the same size: every pixel its own cell, padded border cells empty
    ((5, 3, 3), (257, 130)),  # the smallest grid of the cell path, huge cells
    ((3, 40, 30), (257, 333)),
    ((NUM_CLASSES, 13, 17), (67, 50)),
])
@pytest.mark.parametrize("seed", [0, 1])
def test_ties_edges_and_sizes_give_the_same_ids(shape, size, seed):
    # logits on a 1/4 grid: many exact ties between classes at a cell and between neighbouring cells
    rng = np.random.default_rng(seed + sum(shape))
    logits = np.round(rng.normal(0, 1.5, shape) * 4).astype(np.float32) / 4
    _same_ids(logits, *size)


def test_regions_with_ties_at_the_border_give_the_same_ids():
    # smooth regions (the common case: most cells interior) with a tie band, a tied corner and a tied border
    rng = np.random.default_rng(5)
    small = rng.normal(0, 3, (NUM_CLASSES, 6, 8)).astype(np.float32)
    logits = np.stack([cv2.resize(p, (48, 32), interpolation=cv2.INTER_CUBIC) for p in small])
    logits[3, 10:12] = logits.max(axis=0)[10:12]  # class 3 ties the winner on two rows
    logits[:, 0, 0] = 1.0  # every class tied at a corner
    logits[7, :, -1] = logits[2, :, -1] = logits.max(axis=0)[:, -1] + 1  # classes 2 and 7 tied along the right edge
    _same_ids(logits, 377, 251)


def test_all_equal_logits_take_the_first_class():
    ids, conf = upsample_argmax(np.full((6, 5, 7), 2.5, np.float32), 40, 30)
    assert (ids == 0).all()
    np.testing.assert_allclose(conf, 1 / 6, rtol=1e-6)


@pytest.mark.parametrize("shape, size", [((4, 1, 5), (20, 4)), ((4, 5, 1), (4, 20)), ((6, 2, 9), (40, 7)),
                                         ((5, 6, 8), (4, 3)), ((5, 20, 20), (13, 10)), ((3, 1, 1), (5, 5))])
def test_tiny_or_downscaled_logits_go_through_every_plane(shape, size):
    rng = np.random.default_rng(sum(shape))
    _same_ids(np.round(rng.normal(0, 2, shape) * 4).astype(np.float32) / 4, *size)


def test_confidence_is_exact_where_corners_share_the_logit_vector():
    # logits = one class vector + a per-position constant: the softmax is the same everywhere, so is the bound
    rng = np.random.default_rng(2)
    vector = rng.normal(0, 2, NUM_CLASSES).astype(np.float32)
    logits = vector[:, None, None] + rng.normal(0, 3, (1, 12, 18)).astype(np.float32)
    conf, ref_conf = _same_ids(logits, 143, 95)
    np.testing.assert_allclose(conf, ref_conf, rtol=1e-5)


def test_huge_logits_keep_ids_and_a_finite_bound():
    rng = np.random.default_rng(1)
    logits = rng.normal(0, 300, (5, 6, 7)).astype(np.float32)
    conf, _ = _same_ids(logits, 29, 23)
    assert np.isfinite(conf).all()


def _round_to_float32(x: Fraction) -> np.float32:
    """The float32 nearest to the rational x (ties to even), by exact comparison with its neighbours."""
    guess = np.float32(float(x))
    near = [np.nextafter(guess, np.float32(-np.inf)), guess, np.nextafter(guess, np.float32(np.inf))]
    dist = [abs(Fraction(float(v)) - x) for v in near]
    best = min(dist)
    tied = [v for v, d in zip(near, dist) if d == best]
    return min(tied, key=lambda v: int(np.array(v).view(np.uint32)) & 1)


def test_fma32_rounds_once_even_where_float64_lands_halfway():
    rng = np.random.default_rng(0)
    t = rng.uniform(1, 2, 20000).astype(np.float32)
    d = (np.float32(2.0**-24) / t).astype(np.float32)  # t * d a hair off 2**-24: 1 + t*d near a float32 midpoint
    v = np.ones_like(t)
    s = t.astype(np.float64) * d + v
    halfway = (s.view(np.uint64) & np.uint64(0x1FFFFFFF)) == np.uint64(0x10000000)
    exact = [_round_to_float32(Fraction(float(a)) * Fraction(float(b)) + Fraction(float(c))) for a, b, c in
             zip(t, d, v)]
    got = _fma32(t, d, v)
    assert halfway.sum() > 100 and (s[halfway].astype(np.float32) != np.array(exact)[halfway]).sum() > 10
    np.testing.assert_array_equal(got, np.array(exact, np.float32))
    # and ordinary values, of both signs and any weight in [0, 1]
    t, d, v = rng.random(3000).astype(np.float32), *rng.normal(0, 5, (2, 3000)).astype(np.float32)
    exact = [_round_to_float32(Fraction(float(a)) * Fraction(float(b)) + Fraction(float(c))) for a, b, c in
             zip(t, d, v)]
    np.testing.assert_array_equal(_fma32(t, d, v), np.array(exact, np.float32))


def test_opencv_resize_is_the_two_fused_passes_the_cell_path_repeats():
    # the premise of the boundary cells: OpenCV's float bilinear resize is a horizontal then a vertical pass of
    # v0 + t * (v1 - v0), rounded once, with t the fraction of (x + 0.5) * src / dst - 0.5 computed in double
    rng = np.random.default_rng(3)
    for h, w, height, width in [(128, 192, 1000, 1500), (13, 17, 50, 67), (3, 3, 9, 9), (10, 12, 30, 36),
                                (32, 48, 129, 190), (7, 40, 257, 333), (9, 11, 9, 11)]:
        plane = rng.normal(0, 4, (h, w)).astype(np.float32)
        (cy, ty), (cx, tx) = segmenter._axis(height, h), segmenter._axis(width, w)
        (r0, r1), (c0, c1) = segmenter._corners(h), segmenter._corners(w)
        left, right = plane[:, c0[cx]], plane[:, c1[cx]]
        across = _fma32(tx[None, :], right - left, left)
        mine = _fma32(ty[:, None], across[r1[cy]] - across[r0[cy]], across[r0[cy]])
        np.testing.assert_array_equal(mine, cv2.resize(plane, (width, height), interpolation=cv2.INTER_LINEAR))
