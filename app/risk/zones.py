"""Landing-zone finder: ranked, explained candidate discs on a risk map (numpy + OpenCV only, pure).

The search (:func:`find_zones`, :func:`no_zone_reason`, :func:`search_info`) takes its rules and weights from
:class:`app.risk.zone_params.ZoneParams`; :func:`app.risk.metrics.zone_hits` checks proposals against a true map.

A *zone* is a disc of radius ``r`` pixels (the rasterised disc: pixels ``q`` with ``|q - c| <= r``)
around an integer centre ``c = (x, y)``. With ``k = ZoneParams.max_level`` a centre is **feasible** iff

1. the disc holds no pixel of level ``>= k``; *unknown* pixels (255, or any value outside 0..5) count as
   level ``>= k`` for every ``k``, i.e. unknown ground is never landed on;
2. for each level ``L`` with a buffer ``b_L``, no disc pixel lies within ``b_L`` of a pixel of level ``>= L``
   (0..5 only). So a level never gets a smaller buffer than a lower one: ``{3: r, 4: 2r, 5: 4r}``
   (the default) keeps a disc edge ``4r`` from people and ``2r`` from cars, dogs and conflicting objects;
3. unless ``border_forbidden=False``, the disc lies inside the image (ground outside the frame is unseen);
4. with a *doubt* map (the calibrated ``P(level >= k)`` per pixel, at any resolution of the image) and
   ``ZoneParams.max_doubt``, every disc pixel's doubt is at most ``max_doubt``: the ground is *confidently*
   safe, not only most probably. Doubtful pixels join the unknown ones of condition 1.

Uncertain pixels of a drawn map (``UNCERTAIN_BASE + L``) are unknown for condition 1 and grow no buffer in
condition 2: buffers keep a zone away from *probable* hazards.

These are tested exactly with Euclidean distance transforms (``cv2.distanceTransform``, ``DIST_L2``,
``DIST_MASK_PRECISE``): with ``d_S(c)`` the distance from ``c`` to the nearest pixel of set ``S``,
condition 1 is ``d_{>=k}(c) > r``, condition 2 is ``d_{>=L}(c) > r + b_L`` (by the triangle inequality every
disc pixel is then more than ``b_L`` away), condition 3 is ``min(x + 1, y + 1, W - x, H - y) > r``.
Comparisons carry a 1e-3 px safety margin against float32 rounding, so the guarantees are exact.

**Grid.** Centres are searched on a grid of stride ``s`` px (``ZoneParams.stride``, or automatically
``s = max(1, ceil(sqrt(H * W / max_candidates)))``; 1 for images up to 250 000 px, 10 for 6000x4000 with the
default ``max_candidates``). Distances are computed at full resolution (one image-size float32 map at a
time) and read at the grid points, so feasibility is exact at every grid centre; a feasible region narrower
than ``s`` may be missed. Mean risk and uncertain share are computed on ``s x s`` block means filtered with
a disc of radius ``r / s`` (exact for ``s = 1``, a close approximation otherwise).

**Score** (lower is better, in [0, 1])::

    score = (w_risk * t_risk + w_hazard * t_hazard + w_uncertain * t_uncertain + w_centre * t_centre)
            / (w_risk + w_hazard + w_uncertain + w_centre)

    t_risk      = mean level inside the disc / max(k - 1, 1)          (0 = all ideal ground)
    t_hazard    = exp(-clearance / hazard_scale_px)                 0 when the image has no hazard;
                  clearance = distance from the disc edge to the nearest pixel of level >= 3 (HAZARD_LEVEL),
                  hazard_scale_px defaults to max(2 r, 10 % of the image diagonal, 1 px)
    t_uncertain = share of disc pixels with confidence < confidence_threshold (0 without a confidence map)
    t_centre    = distance from the image centre / half the image diagonal

Each term lies in [0, 1]; without a confidence map the uncertain term and its weight are left out of both
sums; a zero sum of weights gives score 0 everywhere. Ties go to the upper-left centre.
The ``top_n`` zones are picked greedily, best first, with centres at least ``min_separation_px`` apart
(default ``2 r``: discs do not overlap).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from app.risk.maps import distance_to
from app.risk.scale import GroundScale
from app.risk.taxonomy import IGNORE_INDEX, LEVELS, NUM_LEVELS
from app.risk.zone_params import SCORE_FORMULA, ResolvedParams, ZoneParams

HAZARD_LEVEL = 3
"""Levels from here up are *hazards*: distances to them are scored and given as reasons."""

EPS_PX = 1e-3
"""Safety margin (px) on every distance comparison."""


@dataclass(frozen=True)
class Hazard:
    """The nearest pixel of one hazard level, seen from a zone centre."""

    level: int
    distance_px: float
    distance_m: float | None

    @property
    def name(self) -> str:
        return LEVELS[self.level].name

    def to_dict(self) -> dict:
        return {"kind": "hazard", "level": self.level, "name": self.name, "distance_px": round(self.distance_px, 1),
                "distance_m": None if self.distance_m is None else round(self.distance_m, 3)}


@dataclass(frozen=True)
class Zone:
    """A landing zone in the risk map's (= input image's) pixel coordinates; ``x`` column, ``y`` row."""

    x: int
    y: int
    radius_px: float
    radius_m: float | None
    score: float
    mean_risk: float
    uncertain_share: float | None
    hazards: tuple[Hazard, ...] = ()
    terms: dict = field(default_factory=dict, compare=False)

    @property
    def reasons(self) -> list[dict]:
        """Nearest pixel of each hazard level present (nearest first), then mean risk and uncertain share."""
        out = [h.to_dict() for h in self.hazards]
        out.append({"kind": "mean_risk", "value": round(self.mean_risk, 4)})
        if self.uncertain_share is not None:
            out.append({"kind": "uncertain_share", "value": round(self.uncertain_share, 4)})
        return out

    def to_dict(self) -> dict:
        return {"x": self.x, "y": self.y, "radius_px": round(self.radius_px, 2),
                "radius_m": None if self.radius_m is None else round(self.radius_m, 3),
                "score": round(self.score, 5), "reasons": self.reasons}


def level_map(risk: object) -> np.ndarray:
    """(H, W) uint8 levels with every value outside 0..5 as 255 (unknown); ValueError for non-integer maps."""
    a = np.asarray(risk)
    if a.ndim != 2:
        raise ValueError(f"risk map must be 2-D (H, W), got shape {a.shape}")
    if a.dtype == np.uint8:
        return a
    if a.dtype == bool or not np.issubdtype(a.dtype, np.integer):
        raise ValueError(f"risk map must hold integer levels, got dtype {a.dtype}")
    return np.where((a >= 0) & (a < NUM_LEVELS), a, IGNORE_INDEX).astype(np.uint8)


def _confidence(conf: object, shape: tuple[int, int], thr: float) -> np.ndarray:
    """(H, W) uint8 mask, 1 where uncertain (below ``thr``, or NaN)."""
    c = np.asarray(conf)
    if c.shape != shape:
        raise ValueError(f"confidence map shape {c.shape} differs from the risk map's {shape}")
    if c.dtype == np.uint8:
        return (c < thr * 255).astype(np.uint8)
    if c.dtype == bool or not np.issubdtype(c.dtype, np.number):
        raise ValueError(f"confidence map must be numeric, got dtype {c.dtype}")
    return (~(c >= thr)).astype(np.uint8)


def _grid_distance(mask: np.ndarray, oy: int, ox: int, s: int) -> np.ndarray | None:
    """Exact Euclidean distance to the nearest True pixel, read at the grid; None when ``mask`` is empty."""
    if not mask.any():
        return None
    return distance_to(mask)[oy::s, ox::s].copy()


def _disc_mean(values: np.ndarray, gh: int, gw: int, radius_cells: float) -> np.ndarray:
    """Mean of a uint8 (H, W) map over a disc around every grid point: block means, then a disc filter."""
    blocks = values.astype(np.float32) if values.shape == (gh, gw) else \
        cv2.resize(values, (gw, gh), interpolation=cv2.INTER_AREA).astype(np.float32)
    rc = min(radius_cells, float(max(gh, gw)))
    n = int(math.floor(rc + EPS_PX))
    yy, xx = np.mgrid[-n:n + 1, -n:n + 1]
    kernel = ((yy * yy + xx * xx) <= rc * rc + EPS_PX).astype(np.float32)
    total = cv2.filter2D(blocks, -1, kernel, borderType=cv2.BORDER_CONSTANT)
    count = cv2.filter2D(np.ones_like(blocks), -1, kernel, borderType=cv2.BORDER_CONSTANT)
    return total / np.maximum(count, 1e-6)


@dataclass
class _Grid:
    """The centre grid of a search and which centres are feasible; ``reason`` says why none is (else None)."""

    feasible: np.ndarray
    gy: np.ndarray
    gx: np.ndarray
    ys: np.ndarray
    xs: np.ndarray
    s: int
    d_level: dict[int, np.ndarray]
    reason: str | None


def _feasibility(lv: np.ndarray, rp: ResolvedParams, scale: GroundScale | None, in_order: bool = True) -> _Grid:
    """Feasible centres of the grid (module docstring), checked in order: inside the image, clear of levels
    >= k by the radius, clear of each buffered level by radius + buffer; the first check that leaves none is
    the reason no zone fits, said in words (metres too, with a scale). ``in_order`` False (:func:`find_zones`,
    which needs only whether a centre is left): the buffers are checked from the highest level down (the
    default's widest first), so a map whose people's buffer leaves no place takes no distance to the other
    levels (the same feasible centres; the reason is then that of the first check that left none in this order).
    Each hazard level's distance is taken when a check first needs it, and for every level present once a centre
    is left."""
    params, (h, w) = rp.params, lv.shape
    r, k = rp.radius_px, params.max_level

    def size(px: float) -> str:
        return f"{px:.0f} px" + (f" ({scale.to_metres(px):.1f} m)" if scale is not None else "")

    s = rp.stride_for((h, w))
    oy, ox = min(s // 2, (h - 1) // 2), min(s // 2, (w - 1) // 2)
    ys, xs = np.arange(oy, h, s), np.arange(ox, w, s)
    gy, gx = np.meshgrid(ys, xs, indexing="ij")
    grid = _Grid(np.ones(gy.shape, dtype=bool), gy, gx, ys, xs, s, {}, None)
    if params.border_forbidden:
        edge = np.minimum(np.minimum(gx + 1, gy + 1), np.minimum(w - gx, h - gy))
        grid.feasible &= edge > r + EPS_PX
        if not grid.feasible.any():
            grid.reason = (f"the radius {size(r)} does not fit inside the image ({w} x {h} px): the disc needs "
                           f"{size(2 * r)} of ground across")
            return grid
    d_base = _grid_distance(lv >= k, oy, ox, s)
    if d_base is not None:
        widest = float(d_base[grid.feasible].max()) if grid.feasible.any() else 0.0
        grid.feasible &= d_base > r + EPS_PX
        if not grid.feasible.any():
            grid.reason = (f"no place is {size(r)} from every pixel of level {k} or higher, uncertain or in doubt "
                           f"(P(level >= {k}) above {rp.params.max_doubt}): the widest open ground leaves "
                           f"{size(widest)}; lower the radius or raise the zone level")
            return grid
    del d_base
    counts = np.bincount(lv.ravel(), minlength=256)
    present = [L for L in range(HAZARD_LEVEL, NUM_LEVELS) if counts[L]]

    def level_distance(L: int) -> np.ndarray:  # to the nearest pixel of hazard level L, exactly
        if L not in grid.d_level:
            grid.d_level[L] = _grid_distance(lv == L, oy, ox, s)
        return grid.d_level[L]

    for L, b in sorted(rp.buffers_px.items(), reverse=not in_order):
        if L >= HAZARD_LEVEL:
            ds = [level_distance(m) for m in present if m >= L]
            d = np.minimum.reduce(ds) if ds else None
        else:
            d = _grid_distance((lv >= L) & (lv < NUM_LEVELS), oy, ox, s) if counts[L:NUM_LEVELS].any() else None
        if d is not None:
            grid.feasible &= d > r + b + EPS_PX
            if not grid.feasible.any():
                grid.reason = (f"the buffer of {size(b)} around level {L} and higher (plus the radius {size(r)}) "
                               "leaves no place; lower that buffer or the radius")
                return grid
    grid.d_level = {L: level_distance(L) for L in present}  # level order, as the zones' reasons list them
    return grid


def zone_levels(risk: object, params: ZoneParams, doubt: np.ndarray | None = None) -> np.ndarray:
    """The map a search runs on: :func:`level_map` of ``risk``, with pixels whose ``doubt`` (``P(level >= k)``,
    resized to the map bilinearly) exceeds ``params.max_doubt`` set unknown (255)."""
    lv = level_map(risk)
    if doubt is None or params.max_doubt is None or lv.size == 0:
        return lv
    d = np.asarray(doubt, dtype=np.float32)
    if d.ndim != 2:
        raise ValueError(f"doubt map must be 2-D, got shape {d.shape}")
    if d.shape != lv.shape:
        d = cv2.resize(d, (lv.shape[1], lv.shape[0]), interpolation=cv2.INTER_LINEAR)
    doubtful = d > params.max_doubt + 1e-6
    if not doubtful.any():
        return lv
    out = lv.copy()
    out[doubtful] = IGNORE_INDEX
    return out


def no_zone_reason(risk: np.ndarray, params: ZoneParams, scale: GroundScale | None = None,
                   doubt: np.ndarray | None = None) -> str | None:
    """Why :func:`find_zones` finds no zone on ``risk`` with ``params`` (None when some centre is feasible)."""
    lv = zone_levels(risk, params, doubt)
    if lv.shape[0] == 0 or lv.shape[1] == 0:
        return "the image is empty"
    return _feasibility(lv, params.resolve(scale), scale).reason


def find_zones(risk: np.ndarray, params: ZoneParams, scale: GroundScale | None = None,
               confidence: np.ndarray | None = None, doubt: np.ndarray | None = None) -> list[Zone]:
    """Ranked landing zones (best first, at most ``params.top_n``) on an (H, W) risk map; [] when none fit.

    ``confidence``: optional (H, W) softmax confidence (float 0..1, or uint8 0..255) for the uncertain term;
    ``doubt``: optional calibrated ``P(level >= max_level)`` (any resolution of the image) for condition 4.
    See the module docstring for the feasibility rules, the grid and the score.
    """
    if not isinstance(params, ZoneParams):
        raise ValueError(f"params must be ZoneParams, got {type(params).__name__}")
    rp = params.resolve(scale)
    lv = zone_levels(risk, params, doubt)
    shape = (int(lv.shape[0]), int(lv.shape[1]))
    unc_full = _confidence(confidence, shape, params.confidence_threshold) if confidence is not None else None
    h, w = shape
    if h == 0 or w == 0 or params.top_n == 0:
        return []
    r, k = rp.radius_px, params.max_level
    grid = _feasibility(lv, rp, scale, in_order=False)
    if grid.reason is not None:
        return []
    feasible, gy, gx, ys, xs, s, d_level = grid.feasible, grid.gy, grid.gx, grid.ys, grid.xs, grid.s, grid.d_level

    # score terms on the grid, read at the feasible points
    fy, fx = np.nonzero(feasible)
    cy, cx = gy[fy, fx].astype(np.float64), gx[fy, fx].astype(np.float64)
    rc = r / s
    risk_scaled = (np.minimum(lv, NUM_LEVELS - 1) * 51).astype(np.uint8)  # 0..5 -> 0..255, unknown as 5
    mean_risk = np.clip(_disc_mean(risk_scaled, len(ys), len(xs), rc)[fy, fx].astype(np.float64) / 51.0,
                        0.0, NUM_LEVELS - 1)
    del risk_scaled
    t_risk = np.clip(mean_risk / max(k - 1, 1), 0.0, 1.0)
    if unc_full is not None:
        unc = np.clip(_disc_mean(unc_full * 255, len(ys), len(xs), rc)[fy, fx].astype(np.float64) / 255.0, 0, 1)
    else:
        unc = None
    diag = math.hypot(h, w)
    if d_level:
        d_haz = np.minimum.reduce([d[fy, fx] for d in d_level.values()]).astype(np.float64)
        hs = params.hazard_scale_px or max(2 * r, 0.1 * diag, 1.0)
        t_hazard = np.exp(-np.maximum(d_haz - r, 0.0) / hs)
    else:
        t_hazard = np.zeros_like(cx)
    t_centre = np.hypot(cx - (w - 1) / 2, cy - (h - 1) / 2) / max(diag / 2, 1e-9)
    wt = params.weights
    wsum = wt.risk + wt.hazard + wt.centre
    score = wt.risk * t_risk + wt.hazard * t_hazard + wt.centre * t_centre
    if unc is not None:
        score, wsum = score + wt.uncertain * unc, wsum + wt.uncertain
    score = score / wsum if wsum > 0 else np.zeros_like(score)

    # greedy non-maximum suppression, best (lowest) first; ties to the upper-left
    order = np.lexsort((cx, cy, score))
    picked: list[int] = []
    sep2 = rp.min_separation_px ** 2
    while order.size and len(picked) < params.top_n:
        i = int(order[0])
        picked.append(i)
        rest = order[1:]
        far = (cx[rest] - cx[i]) ** 2 + (cy[rest] - cy[i]) ** 2 >= sep2 - EPS_PX
        order = rest[far]

    mpp = scale.metres_per_pixel if scale is not None else None
    zones = []
    for i in picked:
        hz = sorted(
            (Hazard(L, float(d[fy[i], fx[i]]), None if mpp is None else float(d[fy[i], fx[i]]) * mpp)
             for L, d in d_level.items()),
            key=lambda z: (z.distance_px, -z.level))
        terms = {"risk": float(t_risk[i]), "hazard": float(t_hazard[i]), "centre": float(t_centre[i]),
                 "uncertain": None if unc is None else float(unc[i])}
        zones.append(Zone(int(cx[i]), int(cy[i]), r, None if mpp is None else r * mpp, float(score[i]),
                          float(mean_risk[i]), None if unc is None else float(unc[i]), tuple(hz), terms))
    return zones


def search_info(params: ZoneParams, shape: tuple[int, int], scale: GroundScale | None = None) -> dict:
    """The settings a zone search used, for the JSON next to ``landing_zones`` (scale shown with metric values)."""
    rp = params.resolve(scale)
    mpp = scale.metres_per_pixel if scale is not None else None
    return {
        "max_level": params.max_level,
        "radius_px": round(rp.radius_px, 2),
        "radius_m": None if mpp is None else round(rp.radius_px * mpp, 3),
        "buffers_px": {str(k): round(v, 2) for k, v in rp.buffers_px.items()},
        "buffers_m": None if mpp is None else {str(k): round(v * mpp, 3) for k, v in rp.buffers_px.items()},
        "buffers_source": rp.buffers_source,
        "min_separation_px": round(rp.min_separation_px, 2),
        "border_forbidden": params.border_forbidden,
        "confidence_threshold": params.confidence_threshold,
        "max_doubt": params.max_doubt,
        "stride_px": rp.stride_for(shape),
        "weights": params.weights.to_dict(),
        "score": SCORE_FORMULA,
        "scale": None if scale is None else scale.to_dict(),
    }
