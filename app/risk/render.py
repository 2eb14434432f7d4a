"""Rendering: colourised class and risk maps with the paper's palettes, overlays, confidence heat maps,
a legend image and PNG/JPEG encoding. Arrays in, RGB uint8 arrays (or bytes) out."""

from __future__ import annotations

import cv2
import numpy as np

from app.risk.decision import UNCERTAIN_BASE, uncertain_mask
from app.risk.taxonomy import CLASSES, LEVELS, NUM_LEVELS, class_palette, level_palette

_CLASS_PAL = class_palette()
_LEVEL_PAL = level_palette()
_LEVEL_PAL[UNCERTAIN_BASE + 1:UNCERTAIN_BASE + NUM_LEVELS] = _LEVEL_PAL[1:NUM_LEVELS]
HATCH_PX = 4
"""Uncertain pixels are drawn in the colour of the level they are treated as, hatched with white diagonal
stripes ``HATCH_PX`` wide (every other stripe)."""
HATCH_RGB = (255, 255, 255)


def _colorize(ids: np.ndarray, palette: np.ndarray) -> np.ndarray:
    """``palette[ids]`` (a 256-entry palette); for uint8 ids through OpenCV's table lookup, several times
    faster than indexing."""
    if ids.dtype != np.uint8:
        return palette[ids]
    return cv2.LUT(cv2.merge([ids, ids, ids]), palette[:, None, :])


def colorize_classes(class_ids: np.ndarray) -> np.ndarray:
    """(H, W) ids -> (H, W, 3) RGB in the SDD palette (255/unknown ids white)."""
    return _colorize(class_ids, _CLASS_PAL)


def colorize_levels(risk: np.ndarray) -> np.ndarray:
    """(H, W) levels -> (H, W, 3) RGB: 0 blue, 1 cyan, 2 green, 3 yellow, 4 orange, 5 red; an uncertain pixel
    (treat as level L) in L's colour hatched with white diagonal stripes."""
    rgb = _colorize(risk, _LEVEL_PAL)
    u = uncertain_mask(risk)
    if u.any():
        h, w = risk.shape
        p = 2 * HATCH_PX  # the stripes repeat every p px along x + y: one p x p bool tile, no int index planes
        tile = (np.add.outer(np.arange(p), np.arange(p)) // HATCH_PX) % 2 == 0
        rgb[u & np.tile(tile, (h // p + 1, w // p + 1))[:h, :w]] = HATCH_RGB
    return rgb


def overlay(image: np.ndarray, colors: np.ndarray, alpha: float = 0.5) -> np.ndarray:
    """Blend ``colors`` over ``image``: ``(1 - alpha) * image + alpha * colors``."""
    if not 0.0 <= alpha <= 1.0:
        raise ValueError("alpha must be in [0, 1]")
    if image.shape != colors.shape:
        raise ValueError(f"image {image.shape} and colours {colors.shape} differ in shape")
    return cv2.addWeighted(image, 1.0 - alpha, colors, alpha, 0.0)


def confidence_heatmap(confidence: np.ndarray) -> np.ndarray:
    """(H, W) float in [0, 1] -> (H, W, 3) RGB, inferno colour map (dark = uncertain, bright = sure)."""
    q = np.clip(confidence * 255.0 + 0.5, 0, 255).astype(np.uint8)
    return cv2.cvtColor(cv2.applyColorMap(q, cv2.COLORMAP_INFERNO), cv2.COLOR_BGR2RGB)


def quantize_confidence(confidence: np.ndarray) -> np.ndarray:
    """(H, W) float in [0, 1] -> (H, W) uint8 0..255, the stored confidence PNG."""
    return np.clip(confidence * 255.0 + 0.5, 0, 255).astype(np.uint8)


def legend_image(kind: str = "risk", row_h: int = 22, width: int = 360) -> np.ndarray:
    """Legend as an RGB image: swatch + name for each risk level (``risk``) or SDD class (``classes``)."""
    if kind == "risk":
        items = [(lv.color, f"{lv.level}  {lv.name}") for lv in LEVELS]
    elif kind == "classes":
        items = [(c.color, f"{c.id:2d}  {c.name}") for c in CLASSES]
    else:
        raise ValueError("kind must be 'risk' or 'classes'")
    img = np.full((row_h * len(items) + 8, width, 3), 255, dtype=np.uint8)
    for i, (color, text) in enumerate(items):
        y = 4 + i * row_h
        cv2.rectangle(img, (6, y + 3), (6 + 2 * row_h, y + row_h - 3), tuple(int(v) for v in color), -1)
        cv2.rectangle(img, (6, y + 3), (6 + 2 * row_h, y + row_h - 3), (60, 60, 60), 1)
        cv2.putText(img, text, (14 + 2 * row_h, y + row_h - 6), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (20, 20, 20), 1,
                    cv2.LINE_AA)
    return img


def encode_png(array: np.ndarray, compression: int = 3, flat: bool = True) -> bytes:
    """PNG bytes of an (H, W) grey/id array, an (H, W, 3) RGB or an (H, W, 4) RGBA array.

    Every row uses the "up" filter rather than libpng's per-row search (2-4x faster, files no larger);
    ``flat`` content (class/risk maps, their colours, confidence) is deflated with the run-length strategy,
    which is faster still and smaller for piecewise-constant maps; photographic overlays pass ``flat=False``.
    """
    if array.ndim == 2:
        data = array
    else:
        data = cv2.cvtColor(array, cv2.COLOR_RGBA2BGRA if array.shape[2] == 4 else cv2.COLOR_RGB2BGR)
    params = [cv2.IMWRITE_PNG_COMPRESSION, compression, cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_UP]
    if flat:
        params += [cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_RLE]
    ok, buf = cv2.imencode(".png", data, params)
    if not ok:
        raise ValueError("PNG encoding failed")
    return buf.tobytes()


def encode_jpeg(rgb: np.ndarray, quality: int = 90) -> bytes:
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return buf.tobytes()


def draw_zones(rgb: np.ndarray, zones, scale: float = 1.0, color: tuple[int, int, int] = (255, 255, 255),
               thickness: int | None = None) -> np.ndarray:
    """A copy of ``rgb`` with landing zones drawn: a circle per zone and its rank (1 = best) beside it.

    ``zones`` are :class:`app.risk.zones.Zone` objects or their ``to_dict()`` form, best first, in the
    coordinates of the full image; ``scale`` maps them onto ``rgb`` (e.g. 0.25 for a quarter-size preview).
    Circles are drawn white on a black outline so they read on every risk colour.
    """
    out = np.ascontiguousarray(rgb).copy()
    h, w = out.shape[:2]
    t = thickness or max(1, round(max(h, w) / 500))
    font = max(0.4, max(h, w) / 1200)
    for rank, z in enumerate(zones, start=1):
        x, y, r = (z["x"], z["y"], z["radius_px"]) if isinstance(z, dict) else (z.x, z.y, z.radius_px)
        c = (round(x * scale), round(y * scale))
        rr = max(2, round(r * scale))
        cv2.circle(out, c, rr, (0, 0, 0), t + 2, cv2.LINE_AA)
        cv2.circle(out, c, rr, color, t, cv2.LINE_AA)
        cv2.drawMarker(out, c, color, cv2.MARKER_CROSS, max(4, rr // 3), t, cv2.LINE_AA)
        org = (min(w - 1, c[0] + round(rr * 0.75)), max(12, c[1] - round(rr * 0.75)))
        cv2.putText(out, str(rank), org, cv2.FONT_HERSHEY_SIMPLEX, font, (0, 0, 0), t + 2, cv2.LINE_AA)
        cv2.putText(out, str(rank), org, cv2.FONT_HERSHEY_SIMPLEX, font, color, t, cv2.LINE_AA)
    return out
