"""Pre/post-processing (fit_size, padding, normalisation, upsampling by hand) and the Segmenter size policies, run
on the tiny real ONNX model of conftest (upsample_argmax against the full algorithm: tests/ml/test_upsample_argmax.py).
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from app.ml.processing import (
    IMAGENET_MEAN,
    IMAGENET_STD,
    STRIDE,
    fit_size,
    normalize,
    pad_to_stride,
    resize_image,
)
from app.ml.scale_policy import tile_starts
from app.ml.segmenter import POLICIES, Segmentation, Segmenter, _window, upsample_argmax
from app.risk.taxonomy import NUM_CLASSES
from tests.ml.test_upsample_argmax import full_upsample


def _smooth_image(w: int, h: int, seed: int = 0) -> np.ndarray:
    """Smooth synthetic RGB (blobs + gradients), deterministic."""
    rng = np.random.default_rng(seed)
    small = rng.integers(0, 256, (max(2, h // 16), max(2, w // 16), 3)).astype(np.uint8)
    img = cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC)
    return np.ascontiguousarray(img)


# --------------------------------------------------------------------------------------------- fit_size


@pytest.mark.parametrize(
    "w, h, expected",
    [
        (1500, 1000, (768, 512)),  # landscape 3:2, scale 0.512
        (1000, 1500, (512, 768)),  # portrait fitted to the transposed box
        (300, 200, (300, 200)),  # already inside the box: kept
        (200, 300, (200, 300)),  # small portrait: kept
        (768, 512, (768, 512)),  # exactly the box
        (6000, 4000, (768, 512)),  # scale 0.128
        (4000, 3000, (683, 512)),  # 4:3: scale min(768/4000, 512/3000) = 0.170667 -> 682.67 -> 683, 512
        (3000, 4000, (512, 683)),  # the same, portrait
        (1000, 1000, (512, 512)),  # square counts as landscape: min(0.768, 0.512)
        (10000, 10, (768, 1)),  # an extreme strip keeps at least one pixel
    ],
)
def test_fit_size(w, h, expected):
    assert fit_size(w, h, 768, 512) == expected


def test_fit_size_never_exceeds_box_and_keeps_aspect():
    rng = np.random.default_rng(0)
    for w, h in rng.integers(50, 7000, (200, 2)):
        fw, fh = fit_size(int(w), int(h), 768, 512)
        box_w, box_h = (768, 512) if w >= h else (512, 768)
        assert fw <= box_w and fh <= box_h
        assert fw <= w and fh <= h
        assert abs(fw / fh - w / h) <= w / h * (1 / fh + 1 / fw) + 1e-9  # aspect within rounding


# --------------------------------------------------------------------------------------------- pad / normalize


def test_pad_to_stride_by_hand():
    chw = np.arange(3 * 50 * 70, dtype=np.float32).reshape(3, 50, 70) + 1
    out, (h, w) = pad_to_stride(chw)
    # 50 -> 64 (pad 14), 70 -> 96 (pad 26)
    assert (h, w) == (50, 70)
    assert out.shape == (3, 64, 96)
    np.testing.assert_array_equal(out[:, :50, :70], chw)
    assert (out[:, 50:, :] == 0).all() and (out[:, :, 70:] == 0).all()


def test_pad_to_stride_noop_and_custom_stride():
    chw = np.ones((3, 64, 96), np.float32)
    out, size = pad_to_stride(chw)
    assert out.shape == (3, 64, 96) and size == (64, 96)
    out, size = pad_to_stride(np.ones((3, 5, 9), np.float32), stride=4)
    assert out.shape == (3, 8, 12) and size == (5, 9)
    assert STRIDE == 32


def test_normalize_by_hand():
    img = np.array([[[182, 116, 0]]], dtype=np.uint8)
    mean = np.array([100.0, 116.0, 10.0])
    std = np.array([41.0, 2.0, 5.0])
    # (182 - 100) / 41 = 2, (116 - 116) / 2 = 0, (0 - 10) / 5 = -2
    out = normalize(img, mean, std)
    assert out.shape == (3, 1, 1) and out.dtype == np.float32 and out.flags.c_contiguous
    np.testing.assert_allclose(out[:, 0, 0], [2.0, 0.0, -2.0])


def test_normalize_imagenet_mean_is_zero():
    img = np.full((2, 3, 3), 0, np.uint8)
    img[:] = np.round(IMAGENET_MEAN).astype(np.uint8)  # 124, 116, 104
    out = normalize(img, IMAGENET_MEAN, IMAGENET_STD)
    # (124 - 123.675) / 58.395 = 0.005566, (116 - 116.28) / 57.12 = -0.004902, (104 - 103.53) / 57.375 = 0.008192
    np.testing.assert_allclose(out[:, 0, 0], [0.325 / 58.395, -0.28 / 57.12, 0.47 / 57.375], rtol=1e-4)


def test_normalize_gives_the_whole_image_formula_bit_for_bit():
    # the planes are written channel by channel: the same float32 bits as the formula on the whole image, also
    # for a window of a larger image (a tile: rows not contiguous)
    img = np.random.default_rng(3).integers(0, 256, (70, 90, 3), dtype=np.uint8)
    for view in (img, img[5:61, 7:80]):
        whole = (view.astype(np.float32) - IMAGENET_MEAN) / IMAGENET_STD
        assert normalize(view, IMAGENET_MEAN, IMAGENET_STD).tobytes() == whole.transpose(2, 0, 1).copy().tobytes()


def test_resize_image_identity_and_area():
    img = _smooth_image(40, 30)
    assert resize_image(img, 40, 30) is img
    # INTER_AREA halving averages 2x2 blocks: left block rows (0, 100) -> 50, right block rows (200, 50) -> 125
    tiny = np.zeros((2, 4, 3), np.uint8)
    tiny[0, :2], tiny[1, :2] = 0, 100
    tiny[0, 2:], tiny[1, 2:] = 200, 50
    out = resize_image(tiny, 2, 1)
    assert out.shape == (1, 2, 3)
    np.testing.assert_array_equal(out[0, :, 0], [50, 125])
    # upscaling keeps the requested size
    assert resize_image(img, 80, 60).shape == (60, 80, 3)


# --------------------------------------------------------------------------------------------- softmax / upsampling


def test_softmax_confidence_by_hand():
    # same-size "upsampling" is the identity, so this checks argmax + softmax alone:
    # pixel 0: logits (0, ln 3) -> class 1, p = 3 / (1 + 3) = 0.75
    # pixel 1: logits (2, 0) -> class 0, p = e^2 / (e^2 + 1) = 0.880797
    logits = np.array([[[0.0, 2.0]], [[np.log(3.0), 0.0]]], dtype=np.float32)  # (C=2, H=1, W=2)
    ids, conf = upsample_argmax(logits, 2, 1)
    np.testing.assert_array_equal(ids, [[1, 0]])
    np.testing.assert_allclose(conf, [[0.75, np.e**2 / (np.e**2 + 1)]], rtol=1e-6)
    assert ids.dtype == np.uint8 and conf.dtype == np.float32


def test_softmax_is_stable_for_large_logits():
    logits = np.array([[[1000.0]], [[999.0]]], dtype=np.float32)
    ids, conf = upsample_argmax(logits, 1, 1)
    assert ids[0, 0] == 0
    np.testing.assert_allclose(conf[0, 0], 1 / (1 + np.exp(-1.0)), rtol=1e-6)


@pytest.mark.torch
def test_upsample_argmax_matches_torch_bilinear():
    # torch's bilinear interpolation with align_corners=False is the half-pixel convention the docstring names
    torch = pytest.importorskip("torch")
    rng = np.random.default_rng(0)
    logits = rng.normal(0, 2, (NUM_CLASSES, 12, 17)).astype(np.float32)
    up = torch.nn.functional.interpolate(
        torch.from_numpy(logits)[None], size=(48, 68), mode="bilinear", align_corners=False
    )[0]
    prob, ref_ids = torch.softmax(up, dim=0).max(dim=0)
    top2 = torch.topk(up, 2, dim=0).values
    gap = (top2[0] - top2[1]).numpy()
    ids, conf = upsample_argmax(logits, 68, 48)
    differ = ids != ref_ids.numpy()
    assert (gap[differ] < 1e-4).all()
    # a lower bound of the softmax (tests/ml/test_upsample_argmax.py: the ids are OpenCV's to the bit)
    assert (conf <= prob.numpy() + 1e-5).all() and (conf >= prob.numpy() / 2).all()


def test_upsample_argmax_single_channel():
    ids, conf = upsample_argmax(np.zeros((1, 2, 3), np.float32), 12, 8)
    assert (ids == 0).all()
    np.testing.assert_allclose(conf, 1.0)


def test_upsample_argmax_constant_regions_by_hand():
    # class 2 wins in the left logit column, class 0 in the right one; a 2-cell-wide map upsampled x4 splits
    # in the middle: output columns 0..3 class 2, 4..7 class 0 (bilinear crossover at x = 3.5)
    logits = np.zeros((3, 1, 2), np.float32)
    logits[2, 0, 0] = 4.0
    logits[0, 0, 1] = 4.0
    ids, conf = upsample_argmax(logits, 8, 4)
    np.testing.assert_array_equal(ids, np.tile([2, 2, 2, 2, 0, 0, 0, 0], (4, 1)))
    # at column 0 (source x clamped to 0) the logits are exactly (0, 0, 4): p = e^4 / (e^4 + 2)
    np.testing.assert_allclose(conf[:, 0], np.exp(4) / (np.exp(4) + 2), rtol=1e-6)


# --------------------------------------------------------------------------------------------- tiling helpers


def test_tile_starts_by_hand():
    assert tile_starts(200, 256, 0.25) == [0]  # shorter than a tile
    assert tile_starts(256, 256, 0.25) == [0]
    # step = int(256 * 0.75) // 32 * 32 = 192: range(0, 344, 192) = [0, 192], then the last tile at 344
    assert tile_starts(600, 256, 0.25) == [0, 192, 344]
    # tiles cover the whole length
    for length in (257, 300, 511, 1000, 1501):
        s = tile_starts(length, 256, 0.25)
        assert s[0] == 0 and s[-1] + 256 >= length
        assert all(b - a <= 256 for a, b in zip(s, s[1:]))


def test_window_shape_and_range():
    win = _window(48, 64)
    assert win.shape == (48, 64) and win.dtype == np.float32
    assert win.max() == pytest.approx(1.0) and win.min() == pytest.approx(0.05**2)
    np.testing.assert_allclose(win, win[::-1, ::-1])  # symmetric
    assert win[24, 32] == 1.0 and win[0, 32] < win[6, 32] < win[12, 32]


# --------------------------------------------------------------------------------------------- Segmenter


@pytest.fixture(scope="module")
def seg(tiny_model):
    return Segmenter.from_path(tiny_model, threads=1)


@pytest.fixture(scope="module")
def seg_tile(tiny_model):
    return Segmenter.from_path(tiny_model, threads=1, policy="tile")


def test_card_loaded(seg):
    assert seg.card.input_width == 256 and seg.card.input_height == 192
    assert seg.num_classes == NUM_CLASSES
    assert seg.policy == "auto"


def _check(res: Segmentation, h: int, w: int):
    assert res.class_ids.shape == (h, w) and res.class_ids.dtype == np.uint8
    assert res.confidence.shape == (h, w) and res.confidence.dtype == np.float32
    assert res.class_ids.max() < NUM_CLASSES
    # the softmax probability of the chosen class lies in [1/C, 1]
    assert (res.confidence > 0).all() and (res.confidence <= 1.0 + 1e-6).all()
    assert (res.confidence >= 1 / NUM_CLASSES - 1e-6).all()
    assert set(res.timings_ms) == {"inference", "postprocess"}


def test_predict_300x200(seg, rgb_image):
    res = seg.predict(rgb_image)
    _check(res, 200, 300)
    # the tiny model's biases make more than one class appear
    assert len(np.unique(res.class_ids)) > 1


def test_predict_portrait_1000x1500(seg):
    img = _smooth_image(1000, 1500, seed=1)
    _check(seg.predict(img), 1500, 1000)
    # the network sees the portrait fitted to 171x256 (transposed 256x192 box): logits at ceil(/4) = 43x64
    assert seg.logits(img).shape == (NUM_CLASSES, 64, 43)


def test_downscale_logits_shape(seg, rgb_image):
    # 300x200 fitted to (256, 171): logits (C, ceil(171/4)=43, 256/4=64)
    assert seg.logits(rgb_image).shape == (NUM_CLASSES, 43, 64)


@pytest.mark.parametrize("w, h", [(300, 200), (200, 300), (600, 450)])
def test_tile_policy_output_shape(seg_tile, w, h):
    img = _smooth_image(w, h, seed=w)
    _check(seg_tile.predict(img), h, w)
    # tiles run at native resolution: the logit canvas is ceil(h/4) x ceil(w/4)
    assert seg_tile.logits(img).shape == (NUM_CLASSES, -(-h // 4), -(-w // 4))


def test_tile_scale_keeps_output_size(tiny_model):
    s = Segmenter.from_path(tiny_model, threads=1, policy="tile", tile_scale=0.5)
    img = _smooth_image(600, 400, seed=2)
    _check(s.predict(img), 400, 600)
    assert s.logits(img).shape == (NUM_CLASSES, 50, 75)  # 300x200 scaled image


def test_tile_smaller_than_tile_equals_downscale(seg, seg_tile):
    img = _smooth_image(200, 150, seed=3)  # inside the 256x192 working box: neither policy resizes
    a, b = seg.predict(img), seg_tile.predict(img)
    np.testing.assert_allclose(seg_tile.logits(img), seg.logits(img), rtol=1e-5, atol=1e-5)
    np.testing.assert_array_equal(a.class_ids, b.class_ids)
    np.testing.assert_allclose(a.confidence, b.confidence, atol=1e-5)


@pytest.mark.parametrize("w, h", [(300, 200), (301, 200), (422, 330)])
def test_tile_blend_reproduces_whole_image_logits(seg, seg_tile, w, h):
    # The tiny model is purely patch-wise (4x4 stride-4 conv, then 1x1 conv): logit cell j depends only on
    # pixels 4j..4j+3. So blending the logits of correctly placed tiles must give exactly the logits of one
    # pass over the whole image, whatever the overlap weights. A tile whose start is not a multiple of 4
    # (e.g. 301 - 256 = 45) would have its cells shifted against the canvas.
    img = _smooth_image(w, h, seed=w + h)
    whole = seg._forward(img, "none")
    np.testing.assert_allclose(seg_tile.logits(img), whole, rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("w, h", [(301, 200), (300, 203)])
def test_tile_policy_covers_every_logit_cell(seg_tile, w, h):
    # Every cell of the 1/4-resolution canvas must receive at least one tile. With w = 301 and 256-wide tiles
    # the last tile starts at x = 45 and lands at canvas column 45 // 4 = 11, covering columns 11..74, while the
    # canvas has ceil(301 / 4) = 76 columns: column 75 would keep all-zero logits (uniform 1/24 confidence).
    img = _smooth_image(w, h, seed=w * h)
    logits = seg_tile.logits(img)
    uncovered = (logits == 0).all(axis=0)
    assert not uncovered.any(), f"{uncovered.sum()} logit cells received no tile"
    res = seg_tile.predict(img)
    assert res.confidence.min() > 1 / NUM_CLASSES + 1e-4


def test_downscale_inside_box_equals_direct_forward(seg, rgb_image):
    img = rgb_image[:150, :200]  # 200x150 fits the box: no resize, one forward pass
    logits = seg.logits(img)
    res = seg.predict(img)
    np.testing.assert_array_equal(res.class_ids, full_upsample(logits, 200, 150)[0])


def test_unknown_policy_raises(tiny_model):
    with pytest.raises(ValueError, match="unknown size policy 'crop'"):
        Segmenter.from_path(tiny_model, policy="crop")
    assert POLICIES == ("auto", "downscale", "tile")


def test_unknown_backend_raises(tiny_model):
    with pytest.raises(ValueError, match="unknown backend 'tensorrt'"):
        Segmenter.from_path(tiny_model, backend="tensorrt")


@pytest.mark.parametrize(
    "bad",
    [np.zeros((20, 30), np.uint8), np.zeros((20, 30, 4), np.uint8), np.zeros((20, 30, 3), np.float32)],
)
def test_predict_refuses_bad_input(seg, bad):
    with pytest.raises(ValueError, match=r"expected an \(H, W, 3\) uint8 RGB image"):
        seg.predict(bad)


def test_predict_is_deterministic(seg, rgb_image):
    a, b = seg.predict(rgb_image), seg.predict(rgb_image)
    np.testing.assert_array_equal(a.class_ids, b.class_ids)
    np.testing.assert_array_equal(a.confidence, b.confidence)
