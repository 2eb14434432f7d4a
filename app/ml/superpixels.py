"""Compact SLIC superpixels in numpy + OpenCV (cv2.ximgproc is not in opencv-python-headless).

Achanta et al.'s SLIC, vectorised: centres start on a grid of step S; each pixel compares itself only with
the centres of its own and the 8 neighbouring grid cells (the 2S x 2S search window of the paper, seen
from the pixel), using CIELAB distance plus ``compactness / S`` times the spatial distance; centres move to
the mean of their pixels. Runs on a working copy of at most ``max_side`` px; ids are row-major grid cells.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from app.ml.processing import fit_longest

MAX_IDS = 65536  # ids travel as R + 256 G of an 8-bit RGB PNG


def slic(rgb: np.ndarray, n_segments: int = 2000, compactness: float = 10.0, iterations: int = 6,
         max_side: int = 1024) -> np.ndarray:
    """int32 superpixel ids (H' x W', the working size: ``rgb`` scaled to at most ``max_side``)."""
    h0, w0 = rgb.shape[:2]
    if (size := fit_longest(w0, h0, max_side)) != (w0, h0):
        rgb = cv2.resize(rgb, size, interpolation=cv2.INTER_AREA)
    h, w = rgb.shape[:2]
    lab = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2LAB).astype(np.float32).reshape(-1, 3)
    step = max(6.0, math.sqrt(h * w / max(1, min(n_segments, MAX_IDS - 1))))  # superpixels of >= 6x6 px
    gy, gx = math.ceil(h / step), math.ceil(w / step)
    ys, xs = np.mgrid[0:h, 0:w]
    ys, xs = ys.ravel().astype(np.float32), xs.ravel().astype(np.float32)
    cell_y = np.minimum((ys // step).astype(np.int32), gy - 1)
    cell_x = np.minimum((xs // step).astype(np.int32), gx - 1)
    # centres: (gy*gx, 5) = L, a, b, y, x, seeded at the cell centres
    cy, cx = np.mgrid[0:gy, 0:gx]
    cy = np.minimum((cy + 0.5) * step, h - 1).ravel()
    cx = np.minimum((cx + 0.5) * step, w - 1).ravel()
    seed = cy.astype(np.int64) * w + cx.astype(np.int64)
    centres = np.concatenate([lab[seed], cy[:, None], cx[:, None]], axis=1).astype(np.float32)
    spatial = (compactness / step) ** 2
    labels = np.zeros(h * w, np.int32)
    for _ in range(iterations):
        best = np.full(h * w, np.inf, np.float32)
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                ny, nx = cell_y + dy, cell_x + dx
                ok = (ny >= 0) & (ny < gy) & (nx >= 0) & (nx < gx)
                k = np.where(ok, ny * gx + nx, 0)
                c = centres[k]  # (N, 5)
                d = ((lab - c[:, :3]) ** 2).sum(1) + spatial * ((ys - c[:, 3]) ** 2 + (xs - c[:, 4]) ** 2)
                d[~ok] = np.inf
                better = d < best
                best[better] = d[better]
                labels[better] = k[better]
        counts = np.bincount(labels, minlength=gy * gx).astype(np.float32)
        feats = np.concatenate([lab, ys[:, None], xs[:, None]], axis=1)
        sums = np.stack([np.bincount(labels, weights=feats[:, j], minlength=gy * gx) for j in range(5)], axis=1)
        live = counts > 0
        centres[live] = (sums[live] / counts[live, None]).astype(np.float32)
    return labels.reshape(h, w)


def encode_ids(ids: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 RGB with id = R + 256 G (B = 0): lossless through PNG and a browser canvas."""
    if int(ids.max(initial=0)) >= MAX_IDS:
        raise ValueError("too many superpixels for a 16-bit id")
    out = np.zeros((*ids.shape, 3), np.uint8)
    out[..., 0] = ids & 0xFF
    out[..., 1] = ids >> 8
    return out


def decode_ids(rgb: np.ndarray) -> np.ndarray:
    return rgb[..., 0].astype(np.int32) + 256 * rgb[..., 1].astype(np.int32)
