"""Model-assisted selection for the mask editor: GrabCut (OpenCV) in a box, seeded by the model's stored class
probabilities and refined by the annotator's foreground / background scribbles.

:func:`grabcut` is pure (an RGB array, a box, optional probabilities and scribbles in; a boolean mask out):
it works on the box plus a margin, downscaled to at most :data:`WORK_SIDE` px, and pastes the result back at
full resolution. :func:`cut_png` reads a media's image and its prediction's probabilities from storage and
answers the mask as a grey PNG (255 = selected); it decodes no more of the image than the cut needs, and never
more than :data:`MAX_SIDE` px on the long side (the smallest stored level, a preview, that gives the box and its
margin :data:`WORK_SIDE` px, :func:`app.maps.images.rgb_at_least`), so a 24 Mpx photograph costs a 2048 px
preview, not a full decode. The editor paints the selected pixels as one undoable command.
How many run at once is :mod:`app.services.assist`'s business.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from app.errors import Invalid
from app.maps.images import rgb_at_least
from app.maps.layers import decode_probs
from app.maps.previews import PREVIEW_SIZES
from app.maps.records import StoredMedia
from app.ml.processing import fit_longest
from app.risk.render import encode_png
from app.risk.taxonomy import CLASSES
from app.storage import Storage

WORK_SIDE = 512
"""GrabCut runs on the box and its margin resized to at most this many px on the long side."""
MIN_BOX = 4
"""A box narrower or lower than this (px of the image) is refused."""
MAX_POINTS = 4096
"""Scribble points per kind (foreground, background) a request may send."""
ITERATIONS = 5
MIN_CONTRAST = 0.2
"""The model seeds GrabCut only when one class is this much more probable inside the box than around it."""
SCRIBBLE_RADIUS = 3  # px of the working image
MAX_SIDE = max(PREVIEW_SIZES)
"""The longest side of the image level a cut decodes at most: a box smaller than :data:`WORK_SIDE` there is cut
at that level's resolution (up to 1/3 of a 6000 px image's)."""


@dataclass(frozen=True)
class Cut:
    """A GrabCut result: the selected pixels (H, W) and how it was seeded ("box", or the model's class)."""

    mask: np.ndarray
    seed: str


Point = Sequence[float]


def check_request(width: int, height: int, box: Sequence[float], fg: Sequence[Point] = (),
                  bg: Sequence[Point] = ()) -> tuple[int, int, int, int]:
    """The box as integer pixel bounds (x0, y0, x1, y1), end-exclusive, after checking it and the scribbles
    against a ``width`` x ``height`` image; :class:`Invalid` (422) with a message otherwise."""
    if len(box) != 4:
        raise Invalid(f"box: expected [x0, y0, x1, y1] (4 numbers), got {len(box)}")
    x0, y0, x1, y1 = (float(v) for v in box)
    if not all(np.isfinite([x0, y0, x1, y1])):
        raise Invalid("box: the corners must be finite numbers")
    if x0 < 0 or y0 < 0 or x1 > width or y1 > height:
        raise Invalid(f"box [{x0:g}, {y0:g}, {x1:g}, {y1:g}] is not inside the image (0..{width} x 0..{height})")
    bx0, by0, bx1, by1 = int(np.floor(x0)), int(np.floor(y0)), int(np.ceil(x1)), int(np.ceil(y1))
    if bx1 - bx0 < MIN_BOX or by1 - by0 < MIN_BOX:
        raise Invalid(f"box: at least {MIN_BOX} x {MIN_BOX} px with x0 < x1 and y0 < y1, "
                      f"got {x1 - x0:g} x {y1 - y0:g}")
    for name, points in (("fg", fg), ("bg", bg)):
        if len(points) > MAX_POINTS:
            raise Invalid(f"{name}: at most {MAX_POINTS} scribble points, got {len(points)}")
        for p in points:
            if len(p) != 2 or not np.isfinite(p).all():
                raise Invalid(f"{name}: each point is [x, y] (2 finite numbers)")
            if not (0 <= p[0] < width and 0 <= p[1] < height):
                raise Invalid(f"{name}: point [{p[0]:g}, {p[1]:g}] is outside the image")
    for p in fg:
        if not (bx0 <= p[0] < bx1 and by0 <= p[1] < by1):
            raise Invalid(f"fg: point [{p[0]:g}, {p[1]:g}] is outside the box (foreground lies inside it)")
    if (bx0, by0, bx1, by1) == (0, 0, width, height) and not bg:
        raise Invalid("the box covers the whole image: leave some of the image outside it, or add background "
                      "(bg) scribbles")
    return bx0, by0, bx1, by1


def _probs_in(probs: np.ndarray, crop: tuple[int, int, int, int], full: tuple[int, int],
              size: tuple[int, int]) -> np.ndarray:
    """(h, w, C) probabilities of the image region ``crop`` (full-resolution px) resampled to ``size`` (w, h)."""
    c, ph, pw = probs.shape
    fx, fy = pw / full[0], ph / full[1]
    x0, y0, x1, y1 = crop
    # the probability cells covering the crop (at least one), then the remaining sub-cell offset by warpAffine
    cx0, cy0 = int(np.floor(x0 * fx)), int(np.floor(y0 * fy))
    cx1, cy1 = max(cx0 + 1, int(np.ceil(x1 * fx))), max(cy0 + 1, int(np.ceil(y1 * fy)))
    cells = np.ascontiguousarray(probs[:, cy0:min(cy1, ph), cx0:min(cx1, pw)].transpose(1, 2, 0), np.float32)
    sx, sy = size[0] / ((x1 - x0) * fx), size[1] / ((y1 - y0) * fy)  # work px per probability cell
    ox, oy = (cx0 - x0 * fx) * sx, (cy0 - y0 * fy) * sy
    # cell centres sit at (i + 0.5) cells: map them to work px centres
    m = np.float32([[sx, 0, ox + 0.5 * sx - 0.5], [0, sy, oy + 0.5 * sy - 0.5]])
    out = np.stack([cv2.warpAffine(np.ascontiguousarray(cells[:, :, k]), m, size, flags=cv2.INTER_LINEAR,
                                   borderMode=cv2.BORDER_REPLICATE) for k in range(c)], axis=2)
    return out


def _crop(rgb: np.ndarray, crop: tuple[int, int, int, int], full: tuple[int, int]) -> np.ndarray:
    """The pixels of ``crop`` (px of an image of ``full`` (W, H) size) in ``rgb``: that image or a smaller level
    of it (at the level's resolution)."""
    fx, fy = rgb.shape[1] / full[0], rgb.shape[0] / full[1]
    x0, y0 = int(np.floor(crop[0] * fx)), int(np.floor(crop[1] * fy))
    x1, y1 = max(x0 + 1, int(np.ceil(crop[2] * fx))), max(y0 + 1, int(np.ceil(crop[3] * fy)))
    return np.ascontiguousarray(rgb[y0:y1, x0:x1])


def _model_seed(mask: np.ndarray, inside: np.ndarray, probs: np.ndarray) -> str | None:
    """Mark the box's pixels probable foreground / background by the class that sets the box apart from its
    margin (most probable inside minus around); None (and ``mask`` unchanged) when no class does."""
    around = ~inside
    p_in = probs[inside].mean(axis=0)
    diff = p_in - probs[around].mean(axis=0) if around.any() else p_in
    k = int(np.argmax(diff))
    if diff[k] < MIN_CONTRAST:
        return None
    fg = inside & (probs[:, :, k] >= 0.5 * float(p_in[k]))
    if fg.sum() < 0.02 * inside.sum():
        return None
    mask[inside] = cv2.GC_PR_BGD
    mask[fg] = cv2.GC_PR_FGD
    return f"model: {CLASSES[k].name} ({k}), {diff[k]:.2f} more probable in the box than around it"


def grabcut(rgb: np.ndarray, box: Sequence[float], probs: np.ndarray | None = None, fg: Sequence[Point] = (),
            bg: Sequence[Point] = (), iterations: int = ITERATIONS, work_side: int = WORK_SIDE,
            size: tuple[int, int] | None = None) -> Cut:
    """GrabCut of the object in ``box`` ([x0, y0, x1, y1], image px) of an (H, W, 3) uint8 image; ``rgb`` may be
    a smaller level of an image of ``size`` (W, H): the box, the scribbles and the result are in that image's px.

    ``probs``: the model's (C, h, w) class probabilities of the whole image (any resolution): where one class
    sets the box apart from its margin, its probability seeds probable foreground / background instead of the
    plain box (GrabCut re-estimates both). ``fg`` / ``bg``: scribble points [x, y] that are certainly object /
    certainly not. The result lies within the box."""
    width, height = size or (rgb.shape[1], rgb.shape[0])
    bx0, by0, bx1, by1 = check_request(width, height, box, fg, bg)
    margin = max(8, round(0.25 * max(bx1 - bx0, by1 - by0)))
    crop = (max(0, bx0 - margin), max(0, by0 - margin), min(width, bx1 + margin), min(height, by1 + margin))
    cw, ch = crop[2] - crop[0], crop[3] - crop[1]
    img = _crop(rgb, crop, (width, height))
    ww, wh = fit_longest(img.shape[1], img.shape[0], work_side)  # no more px than the level holds
    if (ww, wh) != (img.shape[1], img.shape[0]):
        img = cv2.resize(img, (ww, wh), interpolation=cv2.INTER_AREA)
    f = (ww / cw, wh / ch)
    # the box in work px (at least one px inside)
    wx0, wy0 = int(np.floor((bx0 - crop[0]) * f[0])), int(np.floor((by0 - crop[1]) * f[1]))
    wx1 = max(wx0 + 1, int(np.ceil((bx1 - crop[0]) * f[0])))
    wy1 = max(wy0 + 1, int(np.ceil((by1 - crop[1]) * f[1])))
    inside = np.zeros((wh, ww), bool)
    inside[wy0:wy1, wx0:wx1] = True
    mask = np.full((wh, ww), cv2.GC_BGD, np.uint8)
    mask[inside] = cv2.GC_PR_FGD
    seed = _model_seed(mask, inside, _probs_in(probs, crop, (width, height), (ww, wh))) if probs is not None else None
    for points, value in ((bg, cv2.GC_BGD), (fg, cv2.GC_FGD)):
        for x, y in points:
            cv2.circle(mask, (int((x - crop[0]) * f[0]), int((y - crop[1]) * f[1])), SCRIBBLE_RADIUS, int(value), -1)
    mask[~inside & (mask != cv2.GC_FGD)] = cv2.GC_BGD
    if not (mask == cv2.GC_BGD).any() and not (mask == cv2.GC_PR_BGD).any():
        raise Invalid("nothing marks the background: leave some of the image outside the box or add bg scribbles")
    if not np.isin(mask, (cv2.GC_FGD, cv2.GC_PR_FGD)).any():
        raise Invalid("the background scribbles cover the whole box: nothing is left to select")
    bgd, fgd = np.zeros((1, 65), np.float64), np.zeros((1, 65), np.float64)
    cv2.grabCut(img, mask, None, bgd, fgd, iterations, cv2.GC_INIT_WITH_MASK)
    selected = np.isin(mask, (cv2.GC_FGD, cv2.GC_PR_FGD)).astype(np.uint8)
    if (ww, wh) != (cw, ch):
        selected = cv2.resize(selected, (cw, ch), interpolation=cv2.INTER_NEAREST)
    out = np.zeros((height, width), bool)
    out[crop[1]:crop[3], crop[0]:crop[2]] = selected.astype(bool)
    keep = np.zeros_like(out)
    keep[by0:by1, bx0:bx1] = True
    return Cut(out & keep, seed or "box")


def level_side(width: int, height: int, bounds: tuple[int, int, int, int]) -> int:
    """The longest side of the image level a cut of the box ``bounds`` (:func:`check_request`'s) reads, of a
    ``width`` x ``height`` image: one where the box and its margin span :data:`WORK_SIDE` px (their
    full-resolution size, when smaller), at most :data:`MAX_SIDE`."""
    side = max(bounds[2] - bounds[0], bounds[3] - bounds[1])
    span = min(side + 2 * max(8, round(0.25 * side)), max(width, height))  # the box and its margin (grabcut's)
    return min(MAX_SIDE, int(np.ceil(max(width, height) * min(span, WORK_SIDE) / span)))


def cut_png(storage: Storage, media: StoredMedia, probs_sha: str | None, box: Sequence[float],
           fg: Sequence[Point] = (), bg: Sequence[Point] = ()) -> tuple[bytes, Cut]:
    """The GrabCut mask of ``box`` on ``media`` as a grey PNG of the image's size (255 = selected), seeded by
    the stored probabilities ``probs_sha`` (the plain box without), read at the level :func:`level_side` asks."""
    bounds = check_request(media.width, media.height, box, fg, bg)
    rgb = rgb_at_least(storage, media, level_side(media.width, media.height, bounds))
    probs = decode_probs(storage.read("probs", probs_sha)) if probs_sha else None
    cut = grabcut(rgb, box, probs, fg, bg, size=(media.width, media.height))
    return encode_png(cut.mask.astype(np.uint8) * 255, compression=6), cut
