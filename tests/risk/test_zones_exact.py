"""app.risk.zones.find_zones, which checks the buffers from the widest level down and takes each hazard level's
distance only when a check needs it, against the search it replaced (every level's distance first, the buffers
from the lowest level up; its feasibility kept here only): the same zones, scores, terms and reasons, and the same
no_zone_reason, on the shipped model's maps of SDD val images (tests/risk/test_buffers_exact.py's, buffered, with
their confidence and doubt) and on crafted maps: hazards on the borders, no hazard, a radius larger than the map,
random maps."""

from __future__ import annotations

import numpy as np
import pytest

import app.risk.zones as zones
from app.risk.buffers import DEFAULT
from app.risk.decision import tail_probabilities
from app.risk.maps import buffer_levels
from app.risk.scale import GroundScale
from app.risk.tables import default_table
from app.risk.taxonomy import IGNORE_INDEX, NUM_LEVELS
from app.risk.zone_params import ZoneParams
from app.risk.zones import EPS_PX, HAZARD_LEVEL, _Grid, _grid_distance, find_zones, no_zone_reason
from tests.risk.test_buffers_exact import GSD_M, sdd_maps


def ordered_feasibility(lv: np.ndarray, rp, scale) -> _Grid:
    """The reference: app.risk.zones._feasibility up to this change (every hazard level's distance taken before
    the buffers are checked, lowest level first)."""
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
    for L in range(HAZARD_LEVEL, NUM_LEVELS):  # distance to the nearest pixel of each hazard level, exactly
        if counts[L]:
            grid.d_level[L] = _grid_distance(lv == L, oy, ox, s)
    for L, b in rp.buffers_px.items():
        if L >= HAZARD_LEVEL:
            ds = [grid.d_level[m] for m in range(L, NUM_LEVELS) if m in grid.d_level]
            d = np.minimum.reduce(ds) if ds else None
        else:
            d = _grid_distance((lv >= L) & (lv < NUM_LEVELS), oy, ox, s) if counts[L:NUM_LEVELS].any() else None
        if d is not None:
            grid.feasible &= d > r + b + EPS_PX
            if not grid.feasible.any():
                grid.reason = (f"the buffer of {size(b)} around level {L} and higher (plus the radius {size(r)}) "
                               "leaves no place; lower that buffer or the radius")
                return grid
    return grid


def same_zones(monkeypatch, risk, params, scale=None, confidence=None, doubt=None) -> list:
    """Both searches' zones and reasons, asserted equal. OpenCV's precise distance transform differs from call to
    call on the same mask by an ulp or two at times (see the test below), so both searches
    read one transform per mask here: what is compared is which distances each takes and what it makes of them."""
    real, seen = zones.distance_to, {}

    def distance_to(mask: np.ndarray) -> np.ndarray:
        key = (mask.shape, np.packbits(mask).tobytes())
        if key not in seen:
            seen[key] = real(mask)
        return seen[key]

    with monkeypatch.context() as m:
        m.setattr(zones, "distance_to", distance_to)
        got = find_zones(risk, params, scale, confidence=confidence, doubt=doubt)
        reason = no_zone_reason(risk, params, scale, doubt)
        m.setattr(zones, "_feasibility", lambda lv, rp, sc, in_order=True: ordered_feasibility(lv, rp, sc))
        want = find_zones(risk, params, scale, confidence=confidence, doubt=doubt)
        want_reason = no_zone_reason(risk, params, scale, doubt)
    assert got == want and [z.terms for z in got] == [z.terms for z in want]
    assert reason == want_reason
    return got


def test_opencvs_distance_transform_repeats_within_two_ulps(rng=np.random.default_rng(1)):
    """Why same_zones shares one transform per mask: repeated calls on the same mask may differ, by at most two
    ulps (and no threshold of a search comes that close: EPS_PX is 1e-3 px)."""
    for _ in range(100):
        mask = rng.random(tuple(int(v) for v in rng.integers(5, 90, size=2))) < 0.01
        if mask.any():
            a, b = zones.distance_to(mask), zones.distance_to(mask)
            assert (np.abs(a - b) <= 2 * np.spacing(np.maximum(a, b))).all()


def test_the_shipped_models_maps_give_the_same_zones(monkeypatch):
    scale, table = GroundScale(GSD_M, "flight"), default_table()
    found = none = 0
    for m in sdd_maps():
        risk = buffer_levels(m["ruled"], DEFAULT.radii_px(GSD_M))
        doubt = tail_probabilities(m["probs"], table)
        for params in (ZoneParams(radius_m=2.5), ZoneParams(radius_m=0.5), ZoneParams(radius_m=1.0, max_level=3),
                       ZoneParams(radius_m=0.3, max_level=4, top_n=8), ZoneParams(radius_m=0.5, max_doubt=None),
                       ZoneParams(radius_m=0.5, buffers_m={2: 0.2, 4: 1.0})):
            got = same_zones(monkeypatch, risk, params, scale, m["conf"], doubt[params.max_level])
            found, none = found + len(got), none + (not got)
    assert found >= 10 and none >= 1  # zones found, and maps where the buffers leave no place


@pytest.mark.parametrize("y, x", [(0, 0), (0, 59), (39, 0), (39, 59), (0, 30), (20, 0)])
def test_hazards_on_the_borders(monkeypatch, y, x):
    risk = np.zeros((40, 60), np.uint8)
    risk[y, x] = 5
    risk[(y + 20) % 40, (x + 30) % 60] = 4
    risk[(y + 9) % 40, (x + 41) % 60] = 3
    for r in (1, 2, 3, 6):
        same_zones(monkeypatch, risk, ZoneParams(radius_px=r, stride=1))
        same_zones(monkeypatch, risk, ZoneParams(radius_px=r, buffers_px={5: 2 * r, 3: r}, border_forbidden=False))


def test_no_hazard_and_a_radius_larger_than_the_map(monkeypatch):
    empty = np.zeros((30, 50), np.uint8)
    assert len(same_zones(monkeypatch, empty, ZoneParams(radius_px=4))) > 0
    assert same_zones(monkeypatch, empty, ZoneParams(radius_px=40)) == []
    assert same_zones(monkeypatch, np.full((30, 50), 5, np.uint8), ZoneParams(radius_px=2)) == []
    assert same_zones(monkeypatch, np.full((30, 50), IGNORE_INDEX, np.uint8), ZoneParams(radius_px=2)) == []


def test_random_maps(monkeypatch, rng=np.random.default_rng(29)):
    for _ in range(40):
        h, w = (int(v) for v in rng.integers(20, 90, size=2))
        risk = np.zeros((h, w), np.uint8)
        for level in (1, 2, 3, 4, 5, 14, IGNORE_INDEX):
            n = int(rng.integers(0, 5))
            for cy, cx in zip(rng.integers(0, h, n), rng.integers(0, w, n)):
                risk[max(cy - 2, 0):cy + 2, max(cx - 1, 0):cx + 3] = level
        conf = rng.random((h, w)).astype(np.float32)
        params = ZoneParams(radius_px=float(rng.uniform(1, 6)), max_level=int(rng.integers(2, 5)),
                            top_n=int(rng.integers(1, 6)),
                            buffers_px={int(lv): float(rng.uniform(0, 12)) for lv in rng.choice(
                                [1, 2, 3, 4, 5], size=int(rng.integers(1, 4)), replace=False)})
        same_zones(monkeypatch, risk, params, confidence=conf)
