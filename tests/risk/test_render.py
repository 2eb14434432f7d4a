"""Rendering: palettes, overlays, confidence images, legend, PNG/JPEG encoding."""

from __future__ import annotations

import io

import cv2
import numpy as np
import pytest
from PIL import Image

from app.risk.render import (
    colorize_classes,
    colorize_levels,
    confidence_heatmap,
    encode_jpeg,
    encode_png,
    legend_image,
    overlay,
    quantize_confidence,
)
from app.risk.taxonomy import CLASSES, LEVELS, NUM_CLASSES

LEVEL_RGB = {0: (0, 0, 255), 1: (0, 255, 255), 2: (0, 255, 0), 3: (255, 255, 0), 4: (255, 128, 0), 5: (255, 0, 0)}


# --------------------------------------------------------------------------------------------- palettes


def test_colorize_levels_exact():
    risk = np.array([[0, 1, 2], [3, 4, 5], [255, 6, 0]], dtype=np.uint8)
    rgb = colorize_levels(risk)
    assert rgb.shape == (3, 3, 3) and rgb.dtype == np.uint8
    for (y, x), lv in np.ndenumerate(risk):
        assert tuple(rgb[y, x]) == LEVEL_RGB.get(int(lv), (255, 255, 255)), (y, x, lv)


def test_colorize_classes_exact():
    ids = np.arange(NUM_CLASSES, dtype=np.uint8).reshape(4, 6)
    rgb = colorize_classes(ids)
    for c in CLASSES:
        assert tuple(rgb[c.id // 6, c.id % 6]) == c.color
    # person is (255, 22, 96) in the SDD palette; ignore and unknown ids are white
    assert tuple(colorize_classes(np.array([[15]], np.uint8))[0, 0]) == (255, 22, 96)
    np.testing.assert_array_equal(colorize_classes(np.array([[255, 24]], np.uint8)), [[[255] * 3, [255] * 3]])


def test_colorize_does_not_leak_palette():
    # writing into the result must not change later renders (fancy indexing copies)
    out = colorize_levels(np.zeros((2, 2), np.uint8))
    out[:] = 7
    assert tuple(colorize_levels(np.zeros((1, 1), np.uint8))[0, 0]) == (0, 0, 255)


# --------------------------------------------------------------------------------------------- overlay


def _pair(seed=0, shape=(20, 30, 3)):
    rng = np.random.default_rng(seed)
    return rng.integers(0, 256, shape).astype(np.uint8), rng.integers(0, 256, shape).astype(np.uint8)


def test_overlay_alpha_0_is_image_and_1_is_colors():
    img, col = _pair()
    np.testing.assert_array_equal(overlay(img, col, 0.0), img)
    np.testing.assert_array_equal(overlay(img, col, 1.0), col)


def test_overlay_half_by_hand():
    img = np.array([[[100, 0, 40]]], dtype=np.uint8)
    col = np.array([[[200, 100, 255]]], dtype=np.uint8)
    out = overlay(img, col, 0.5)
    # (100 + 200) / 2 = 150, (0 + 100) / 2 = 50, (40 + 255) / 2 = 147.5 -> 147 or 148
    assert out.dtype == np.uint8
    assert out[0, 0, 0] == 150 and out[0, 0, 1] == 50
    assert out[0, 0, 2] in (147, 148)


@pytest.mark.parametrize("alpha", [0.25, 0.5, 0.8])
def test_overlay_formula_random(alpha):
    img, col = _pair(1)
    ref = (1 - alpha) * img.astype(np.float64) + alpha * col.astype(np.float64)
    out = overlay(img, col, alpha)
    assert np.abs(out - ref).max() <= 0.5 + 1e-9  # rounded to the nearest integer


def test_overlay_does_not_modify_inputs():
    img, col = _pair(2)
    a, b = img.copy(), col.copy()
    overlay(img, col, 0.5)
    np.testing.assert_array_equal(img, a)
    np.testing.assert_array_equal(col, b)


@pytest.mark.parametrize("alpha", [-0.1, 1.01])
def test_overlay_bad_alpha(alpha):
    img, col = _pair()
    with pytest.raises(ValueError, match="alpha"):
        overlay(img, col, alpha)


def test_overlay_shape_mismatch():
    with pytest.raises(ValueError, match="differ in shape"):
        overlay(np.zeros((4, 4, 3), np.uint8), np.zeros((4, 5, 3), np.uint8))


# --------------------------------------------------------------------------------------------- confidence


def test_quantize_confidence_by_hand():
    conf = np.array([[0.0, 1.0, 0.5, 0.2], [1 / 255, -0.1, 1.2, 0.999]], dtype=np.float32)
    # round(c * 255): 0, 255, 127.5 + .5 -> 128, 51 + .5 -> 51, 1, clipped 0, clipped 255, 254.745 -> 255
    np.testing.assert_array_equal(quantize_confidence(conf), [[0, 255, 128, 51], [1, 0, 255, 255]])
    assert quantize_confidence(conf).dtype == np.uint8


def test_confidence_heatmap_dark_to_bright():
    conf = np.linspace(0, 1, 256, dtype=np.float32)[None]
    hm = confidence_heatmap(conf)
    assert hm.shape == (1, 256, 3) and hm.dtype == np.uint8
    # inferno: near-black at 0, pale yellow at 1 (RGB order: red > blue at the top end)
    assert hm[0, 0].astype(int).sum() < 20
    assert hm[0, -1, 0] > 240 and hm[0, -1, 1] > 240 and hm[0, -1, 2] < 200
    # brightness grows with confidence (inferno is perceptually monotonic)
    lum = hm[0].astype(float) @ [0.299, 0.587, 0.114]
    assert (np.diff(lum[::16]) > 0).all()


def test_confidence_heatmap_follows_quantisation():
    # values that quantise to the same byte get the same colour
    conf = np.array([[0.5, 0.5005, 0.9]], dtype=np.float32)
    hm = confidence_heatmap(conf)
    np.testing.assert_array_equal(hm[0, 0], hm[0, 1])
    assert not np.array_equal(hm[0, 0], hm[0, 2])


# --------------------------------------------------------------------------------------------- legend


def test_legend_risk_shape_and_swatches():
    img = legend_image("risk")
    # 6 rows of 22 px + 8 px margin, 360 wide
    assert img.shape == (6 * 22 + 8, 360, 3) and img.dtype == np.uint8
    for i, lv in enumerate(LEVELS):
        y = 4 + i * 22 + 11  # middle of the swatch (rows y+3..y+19, cols 6..50)
        assert tuple(img[y, 28]) == lv.color, lv.name
    assert tuple(img[0, 0]) == (255, 255, 255)  # white background
    # text is drawn to the right of the swatches
    assert (img[:, 60:] < 200).any()


def test_legend_classes_shape():
    img = legend_image("classes", row_h=20, width=300)
    assert img.shape == (24 * 20 + 8, 300, 3)
    y = 4 + 15 * 20 + 10  # person row
    assert tuple(img[y, 26]) == (255, 22, 96)


def test_legend_unknown_kind():
    with pytest.raises(ValueError, match="kind"):
        legend_image("levels")


# --------------------------------------------------------------------------------------------- encoding


@pytest.mark.parametrize("flat", [True, False])
def test_png_rgb_round_trip_exact(flat):
    img, _ = _pair(3, (17, 23, 3))
    data = encode_png(img, flat=flat)
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    # PIL reads RGB
    np.testing.assert_array_equal(np.asarray(Image.open(io.BytesIO(data)).convert("RGB")), img)
    # cv2 reads BGR
    bgr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    np.testing.assert_array_equal(bgr[:, :, ::-1], img)


def test_png_id_map_round_trip_exact():
    ids = np.random.default_rng(4).integers(0, 24, (31, 19)).astype(np.uint8)
    ids[0, 0] = 255
    data = encode_png(ids, compression=9)
    pil = Image.open(io.BytesIO(data))
    assert pil.mode == "L" and pil.size == (19, 31)
    np.testing.assert_array_equal(np.asarray(pil), ids)
    np.testing.assert_array_equal(cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED), ids)


def test_png_of_a_flat_map_is_small():
    # a piecewise-constant risk map (four blocks, 720 kB of RGB) deflates to a few kB, and the run-length
    # strategy for flat content beats the default one
    levels = np.zeros((400, 600), np.uint8)
    levels[:200, 300:], levels[200:, :300], levels[200:, 300:] = 2, 4, 5
    rgb = colorize_levels(levels)
    assert len(encode_png(rgb)) < min(4000, len(encode_png(rgb, flat=False)))


def test_png_colour_order_single_pixel():
    red = np.zeros((1, 1, 3), np.uint8)
    red[0, 0] = (255, 0, 0)
    assert Image.open(io.BytesIO(encode_png(red))).convert("RGB").getpixel((0, 0)) == (255, 0, 0)


def test_jpeg_round_trip_close_and_rgb_order():
    img = np.zeros((64, 64, 3), np.uint8)
    img[:, :32] = (255, 0, 0)  # red left
    img[:, 32:] = (0, 0, 255)  # blue right
    data = encode_jpeg(img, quality=95)
    assert data[:2] == b"\xff\xd8"
    back = np.asarray(Image.open(io.BytesIO(data)).convert("RGB")).astype(int)
    assert back.shape == img.shape
    assert np.abs(back[8:56, 4:28] - img[8:56, 4:28]).max() < 12
    assert np.abs(back[8:56, 36:60] - img[8:56, 36:60]).max() < 12


def test_colourising_uint8_and_wider_ids_agree():
    # uint8 maps take OpenCV's table lookup, other dtypes plain indexing: same colours for every id
    ids = np.arange(256, dtype=np.uint8).reshape(16, 16)
    for fn in (colorize_classes, colorize_levels):
        fast, slow = fn(ids), fn(ids.astype(np.int64))
        assert fast.shape == (16, 16, 3) and fast.dtype == np.uint8
        np.testing.assert_array_equal(fast, slow)
    assert tuple(colorize_levels(np.array([[5]], np.uint8))[0, 0]) == LEVEL_RGB[5]
