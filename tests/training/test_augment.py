"""Altitude augmentation: k x k mosaics of shrunk images, and the sampler that draws crops from them."""

from __future__ import annotations

import numpy as np
import pytest

from app.ml.cpu import cpu_info, int8_path
from app.training.dataset import AugmentConfig, CropSampler, MixedSampler, mosaic


def _constant_pairs(n: int, h: int = 60, w: int = 90) -> tuple[list[np.ndarray], list[np.ndarray]]:
    images = [np.full((h, w, 3), 10 * i, dtype=np.uint8) for i in range(n)]
    labels = [np.full((h, w), i, dtype=np.uint8) for i in range(n)]
    return images, labels


@pytest.mark.parametrize("k", [2, 3])
def test_mosaic_places_each_pair_in_its_cell_shrunk_by_k(k):
    images, labels = _constant_pairs(k * k)
    img, lab = mosaic(images, labels, k)
    assert lab.shape == (60 // k * k, 90 // k * k) and img.shape == (*lab.shape, 3)
    ch, cw = 60 // k, 90 // k
    for i in range(k * k):
        r, c = divmod(i, k)
        assert (lab[r * ch:(r + 1) * ch, c * cw:(c + 1) * cw] == i).all()
        assert (img[r * ch:(r + 1) * ch, c * cw:(c + 1) * cw] == 10 * i).all()


def test_mosaic_needs_k_squared_pairs():
    images, labels = _constant_pairs(3)
    with pytest.raises(ValueError, match="2x2 mosaic needs 4"):
        mosaic(images, labels, 2)


def test_sampler_draws_mosaic_crops_that_mix_images():
    images, labels = _constant_pairs(6, 200, 300)
    cfg = AugmentConfig(crop=64, scale_range=(1.0, 1.0), rare_prob=0.0, mosaic_prob=1.0,
                        free_rotation_prob=0.0)
    sampler = CropSampler(images, labels, cfg, seed=3)
    mixed = [len(set(np.unique(sampler.sample()[1])) - {255}) > 1 for _ in range(40)]
    assert any(mixed)  # crops across a cell border show several source images
    plain = CropSampler(images, labels, AugmentConfig(crop=64, scale_range=(1.0, 1.0),
                                                      rare_prob=0.0, free_rotation_prob=0.0), seed=3)
    assert not any(len(set(np.unique(plain.sample()[1])) - {255}) > 1 for _ in range(40))


def test_mixed_sampler_draws_the_extra_images_at_their_share_and_resumes_from_its_state():
    """Base images are labelled 0-4 and extra ones 10-11: the share of crops from the extras is the one asked
    (400 draws at 0.25: 5 standard deviations either side), 0 and 1 draw from one set only, and restoring the
    one generator's state replays the same crops."""
    base = _constant_pairs(5, 120, 180)
    extra = [np.full((120, 180, 3), 200, np.uint8)] * 2, [np.full((120, 180), c, np.uint8) for c in (10, 11)]
    cfg = AugmentConfig(crop=32, rare_prob=0.0, free_rotation_prob=0.0)

    def from_extra(sampler, n=400):
        return np.mean([sampler.sample()[1][16, 16] >= 10 for _ in range(n)])

    assert 0.14 < from_extra(MixedSampler(base, extra, 0.25, cfg, seed=1)) < 0.36
    assert from_extra(MixedSampler(base, extra, 0.0, cfg), 50) == 0.0
    assert from_extra(MixedSampler(base, extra, 1.0, cfg), 50) == 1.0
    assert from_extra(MixedSampler(([], []), extra, 1.0, cfg), 20) == 1.0  # corrections alone need no base
    sampler = MixedSampler(base, extra, 0.5, cfg, seed=2)
    state = sampler.rng.bit_generator.state
    first = sampler.batch(6)
    sampler.rng.bit_generator.state = state
    again = sampler.batch(6)
    assert all(np.array_equal(a, b) for a, b in zip(first, again))
    for share, pairs in ((1.5, (base, extra)), (0.5, (([], []), extra)), (0.5, (base, ([], [])))):
        with pytest.raises(ValueError, match="extra_share"):
            MixedSampler(*pairs, share, cfg)


def test_int8_path_names_the_best_instruction_set():
    assert int8_path({"avx2", "avx512_vnni", "amx_int8"}) == "amx"
    assert int8_path({"avx2", "avx512_vnni"}) == "avx512-vnni"
    assert int8_path({"avx2", "avx_vnni"}) == "avx-vnni"
    assert int8_path({"avx2", "fma"}) == "avx2"
    assert int8_path(set()) == "other"
    info = cpu_info()
    assert info["int8_path"] in {"amx", "avx512-vnni", "avx-vnni", "avx2", "other"} and info["cores"] >= 1


def _checkerboard(w: int, h: int, cell: int) -> tuple[np.ndarray, np.ndarray]:
    yy, xx = np.mgrid[0:h, 0:w]
    lab = ((yy // cell + xx // cell) % 2 + 1).astype(np.uint8)
    return np.repeat(lab[..., None] * 100, 3, axis=2).astype(np.uint8), lab


def _mean_run(lab: np.ndarray) -> float:
    """Mean length of constant runs along the crop's middle row (the crop is rotated by a multiple of 90°)."""
    row = lab[lab.shape[0] // 2]
    row = row[row != 255]
    return row.size / (1 + np.count_nonzero(np.diff(row.astype(int))))


def test_every_image_is_trained_at_the_scale_it_is_predicted():
    # The same ground photographed at 300x200 and at 600x400 (cells of 20 and 40 px): inference fits both into
    # the 150x100 working box (x0.5 and x0.25), so both must reach the network with 10 px cells. A sampler that
    # scaled every image by its first one's factor would show the larger image's cells at 20 px.
    small, large = _checkerboard(300, 200, 20), _checkerboard(600, 400, 40)
    cfg = AugmentConfig(crop=80, working_box=(150, 100), scale_range=(1.0, 1.0), rare_prob=0.0,
                        free_rotation_prob=0.0, brightness=0.0, contrast=(1.0, 1.0))
    for images, labels in ([small[0], large[0]], [small[1], large[1]]), ([large[0]], [large[1]]):
        sampler = CropSampler(list(images), list(labels), cfg, seed=0)
        runs = [_mean_run(sampler.sample()[1]) for _ in range(30)]
        assert 7 < np.median(runs) < 12, runs


def test_a_set_of_class_0_labels_only_still_samples():
    """Issue 35 LOW: one accepted label that is all class 0 made every retrain fail (no rare-class candidates:
    a float index array); the sampler draws plain crops instead."""
    images, labels = [np.full((80, 120, 3), 50, np.uint8)], [np.zeros((80, 120), np.uint8)]
    sampler = CropSampler(images, labels, AugmentConfig(crop=64, rare_prob=1.0), seed=0)
    assert sampler.rare_classes.size == 0
    img, lab = sampler.sample()[:2]
    assert img.shape == (64, 64, 3) and set(np.unique(lab)) <= {0, 255}
