"""Pre- and post-processing shared by every backend and by training.

Shapes: images are (H, W, 3) uint8 RGB; network input is (1, 3, h, w) float32 with h, w multiples of
``STRIDE``; logits are (C, h/4, w/4). Logits are upsampled before the argmax (never the argmax itself).
"""

from __future__ import annotations

import cv2
import numpy as np

STRIDE = 32
"""Input sides must be multiples of this (the encoder's total stride)."""


def normalize(image: np.ndarray, mean: np.ndarray, std: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 -> (3, H, W) float32, ``(x - mean) / std`` per channel on the 0..255 scale, written channel
    by channel into the output planes (the same float32 operations as on the whole image, without its float
    copy and transpose: several times faster)."""
    h, w, _ = image.shape
    out = np.empty((3, h, w), np.float32)
    m, s = mean.astype(np.float32), std.astype(np.float32)
    for c in range(3):
        np.subtract(image[:, :, c], m[c], out=out[c], dtype=np.float32)
        np.divide(out[c], s[c], out=out[c])
    return out


def pad_to_stride(chw: np.ndarray, stride: int = STRIDE) -> tuple[np.ndarray, tuple[int, int]]:
    """Zero-pad (3, H, W) on the bottom/right to multiples of ``stride``; return it and the original (H, W)."""
    _, h, w = chw.shape
    ph, pw = -h % stride, -w % stride
    if ph or pw:
        chw = np.pad(chw, ((0, 0), (0, ph), (0, pw)))
    return chw, (h, w)


def fit_scale(width: int, height: int, max_side_w: int, max_side_h: int) -> float:
    """The factor (at most 1) that fits (width, height) into (max_side_w, max_side_h) in either orientation.

    A portrait image is fitted to the transposed working box, so 1000x1500 uses 512x768 like 1500x1000
    uses 768x512. Images already inside the box keep their size.
    """
    box_w, box_h = (max_side_w, max_side_h) if width >= height else (max_side_h, max_side_w)
    return min(box_w / width, box_h / height, 1.0)


def fit_size(width: int, height: int, max_side_w: int, max_side_h: int) -> tuple[int, int]:
    """Largest (w, h) with the image's aspect that fits the working box (:func:`fit_scale`)."""
    scale = fit_scale(width, height, max_side_w, max_side_h)
    return max(1, round(width * scale)), max(1, round(height * scale))


def fit_longest(width: int, height: int, side: int) -> tuple[int, int]:
    """(w, h) of a (width, height) image whose longest side is brought down to ``side`` (kept when shorter)."""
    return fit_size(width, height, side, side)


def resize_image(image: np.ndarray, width: int, height: int) -> np.ndarray:
    """Area-averaged downscale (or linear upscale) of an RGB image."""
    if image.shape[1] == width and image.shape[0] == height:
        return image
    interp = cv2.INTER_AREA if width < image.shape[1] else cv2.INTER_LINEAR
    return cv2.resize(image, (width, height), interpolation=interp)


IMAGENET_MEAN = np.array([123.675, 116.28, 103.53], dtype=np.float32)
IMAGENET_STD = np.array([58.395, 57.12, 57.375], dtype=np.float32)
"""Normalisation every shipped architecture is trained with (RGB, 0..255 scale); model cards record it."""
