import json

import cv2
import numpy as np
import pytest

from app.risk.metrics import zone_hits
from app.risk.scale import GroundScale
from app.risk.zone_params import ScoreWeights, ZoneParams
from app.risk.zones import Zone, find_zones, search_info

H, W = 400, 600


def nearest(risk: np.ndarray, x: int, y: int, levels) -> float:
    """Brute-force distance from (x, y) to the nearest pixel whose level is in ``levels``."""
    yy, xx = np.nonzero(np.isin(risk, list(levels)))
    return float(np.sqrt((xx - x) ** 2 + (yy - y) ** 2).min()) if yy.size else float("inf")


def disc(shape, x, y, r):
    yy, xx = np.mgrid[: shape[0], : shape[1]]
    return (xx - x) ** 2 + (yy - y) ** 2 <= r * r


def assert_valid(risk, zones, params, scale=None):
    """No disc holds a forbidden pixel, leaves the image, or comes within a buffer of its level or higher."""
    rp = params.resolve(scale)
    for z in zones:
        assert z.radius_px == pytest.approx(rp.radius_px)
        d = disc(risk.shape, z.x, z.y, z.radius_px)
        assert z.x - z.radius_px > -1 and z.x + z.radius_px < risk.shape[1]
        assert z.y - z.radius_px > -1 and z.y + z.radius_px < risk.shape[0]
        inside = risk[d]
        assert not (inside >= params.max_level).any()  # 255 included
        for level, b in rp.buffers_px.items():
            hazard = (risk >= level) & (risk <= 5)
            if hazard.any():
                dist = cv2.distanceTransform((~hazard).view(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
                assert dist[d].min() > b
    for a in zones:
        for b in zones:
            if a is not b:
                assert np.hypot(a.x - b.x, a.y - b.y) >= rp.min_separation_px - 1e-6


def test_people_blob_buffer_and_reasons():
    risk = np.zeros((H, W), np.uint8)
    risk[190:210, 290:310] = 5
    params = ZoneParams(radius_px=10)
    zones = find_zones(risk, params)
    assert 1 <= len(zones) <= 5
    assert_valid(risk, zones, params)
    for z in zones:
        d = nearest(risk, z.x, z.y, [5])
        assert d >= 10 + 40  # radius + people buffer (4 r)
        (reason,) = [r for r in z.reasons if r["kind"] == "hazard"]
        assert reason == {"kind": "hazard", "level": 5, "name": "people", "distance_px": round(d, 1),
                          "distance_m": None}
    assert nearest(risk, zones[0].x, zones[0].y, [5]) > 100  # the best zone keeps well clear
    assert [z.score for z in zones] == sorted(z.score for z in zones)


def test_buffer_is_tight():
    """Just enough room: a free square whose only feasible centre is its middle."""
    risk = np.full((200, 200), 3, np.uint8)
    risk[50:91, 50:91] = 0  # 41 x 41 free; r = 10, level-3 buffer 10 -> centre must be > 20 from level 3
    zones = find_zones(risk, ZoneParams(radius_px=10, buffers_px={3: 10}))
    assert [(z.x, z.y) for z in zones] == [(70, 70)]
    assert find_zones(risk, ZoneParams(radius_px=10, buffers_px={3: 11})) == []  # 21 is not > 21


def test_single_corridor():
    risk = np.full((H, W), 3, np.uint8)
    risk[180:221, :] = 0  # rows 180..220
    risk[:, 500:] = 5
    params = ZoneParams(radius_px=10, top_n=10)  # default buffers: 10 from level 3, 40 from people
    zones = find_zones(risk, params)
    assert zones and all(z.y == 200 for z in zones)
    assert all(z.x + 10 + 40 < 500 for z in zones)
    assert_valid(risk, zones, params)
    z = zones[0]
    levels = [r["level"] for r in z.reasons if r["kind"] == "hazard"]
    assert sorted(levels) == [3, 5]
    dists = [r["distance_px"] for r in z.reasons if r["kind"] == "hazard"]
    assert dists == sorted(dists)  # nearest first


@pytest.mark.parametrize("fill", [2, 3, 5, 255])
def test_all_forbidden_gives_no_zones(fill):
    assert find_zones(np.full((100, 150), fill, np.uint8), ZoneParams(radius_px=5)) == []


def test_odd_inputs_do_not_crash():
    free = np.zeros((60, 80), np.uint8)
    assert find_zones(free, ZoneParams(radius_px=100)) == []  # larger than the image
    assert find_zones(np.zeros((0, 0), np.uint8), ZoneParams(radius_px=3)) == []
    assert find_zones(free, ZoneParams(radius_px=3, top_n=0)) == []
    one = np.full((30, 30), 4, np.uint8)
    one[12, 17] = 0
    (z,) = find_zones(one, ZoneParams(radius_px=0, buffers_px={}))
    assert (z.x, z.y, z.radius_px) == (17, 12, 0.0)
    zs = find_zones(np.zeros((1, 1), np.uint8), ZoneParams(radius_px=0))
    assert [(z.x, z.y) for z in zs] == [(0, 0)]
    # out-of-range values in a wider integer map are unknown ground, hence forbidden
    odd = np.zeros((50, 50), np.int16)
    odd[:, 25:] = -3
    odd[:25, :25] = 7
    zones = find_zones(odd, ZoneParams(radius_px=4, top_n=20, buffers_px={}))
    assert zones and all(z.y - 4 > 24 and z.x + 4 < 25 for z in zones)
    # no border rule: discs may reach past the frame
    zones = find_zones(free, ZoneParams(radius_px=10, border_forbidden=False, weights={"centre": 0}))
    assert any(z.x < 10 or z.y < 10 for z in zones)


def test_random_maps_never_violate(rng=np.random.default_rng(7)):
    for i in range(12):
        h, w = rng.integers(20, 160, size=2)
        noise = cv2.GaussianBlur(rng.random((h, w)).astype(np.float32), (0, 0), 4)
        risk = np.digitize(noise, np.quantile(noise, [0.3, 0.5, 0.7, 0.85, 0.95])).astype(np.uint8)
        risk[rng.random((h, w)) < 0.002] = 255
        params = ZoneParams(max_level=int(rng.integers(1, 7)), radius_px=float(rng.uniform(0, 12)),
                            top_n=int(rng.integers(1, 8)), stride=int(rng.integers(1, 4)),
                            buffers_px={int(lv): float(rng.uniform(0, 10)) for lv in rng.integers(0, 6, size=2)})
        conf = rng.random((h, w)).astype(np.float32) if i % 2 else None
        zones = find_zones(risk, params, confidence=conf)
        assert len(zones) <= params.top_n
        assert_valid(risk, zones, params)
        json.dumps([z.to_dict() for z in zones])


def test_ranking_prefers_lower_mean_risk():
    risk = np.zeros((H, W), np.uint8)
    risk[:, : W // 2] = 1
    zones = find_zones(risk, ZoneParams(radius_px=20, weights=ScoreWeights(centre=0)))
    best = zones[0]
    assert best.x - 20 >= W // 2 and best.mean_risk == pytest.approx(0, abs=1e-6)
    mixed = [z for z in zones if z.mean_risk > 0]
    assert all(z.score > best.score for z in mixed)
    # with the default centre weight ties on risk go to the image centre side
    zones = find_zones(risk, ZoneParams(radius_px=20))
    assert zones[0].x >= W // 2 + 20 and abs(zones[0].y - H / 2) < 2


def test_confidence_lowers_rank_of_uncertain_areas():
    risk = np.zeros((H, W), np.uint8)
    conf = np.full((H, W), 0.9, np.float32)
    conf[:, W // 2 - 30:] = 0.2  # uncertain right part, including the image centre
    zones = find_zones(risk, ZoneParams(radius_px=15), confidence=conf)
    assert zones[0].x + 15 < W // 2 - 30 and zones[0].uncertain_share == pytest.approx(0, abs=1e-6)
    assert {"kind": "uncertain_share", "value": 0.0} in zones[0].reasons
    without = find_zones(risk, ZoneParams(radius_px=15))
    assert abs(without[0].x - (W - 1) / 2) < 2  # without confidence the centre wins
    zones8 = find_zones(risk, ZoneParams(radius_px=15), confidence=(conf * 255).astype(np.uint8))
    assert (zones8[0].x, zones8[0].y) == (zones[0].x, zones[0].y)
    with pytest.raises(ValueError, match="shape"):
        find_zones(risk, ZoneParams(radius_px=15), confidence=conf[:10])


def test_metric_radius_and_buffers():
    scale = GroundScale(0.0075, "exif")
    risk = np.zeros((H, W), np.uint8)
    risk[0:10, 0:10] = 4
    params = ZoneParams(radius_m=0.15, buffers_m={4: 0.3})
    rp = params.resolve(scale)
    assert rp.radius_px == pytest.approx(20) and rp.buffers_px == {4: pytest.approx(40)}
    zones = find_zones(risk, params, scale)
    z = zones[0]
    assert z.radius_px == pytest.approx(20) and z.radius_m == pytest.approx(0.15)
    (hz,) = [r for r in z.reasons if r["kind"] == "hazard"]
    assert hz["distance_m"] == pytest.approx(hz["distance_px"] * 0.0075, abs=1e-3)
    assert_valid(risk, zones, params, scale)
    info = search_info(params, risk.shape, scale)
    assert info["radius_m"] == 0.15 and info["scale"]["label"] == "0.75 cm/px (exif)" and info["stride_px"] == 1
    with pytest.raises(ValueError, match="ground scale"):
        find_zones(risk, params)
    fallback = ZoneParams(radius_m=0.15, radius_px=12, buffers_m={4: 0.3})
    assert fallback.resolve(None).radius_px == 12 and fallback.resolve(None).buffers_source == "default multiples"
    assert find_zones(risk, fallback)[0].radius_m is None


def test_to_dict_shape():
    risk = np.zeros((100, 120), np.uint8)
    risk[5, 5] = 5
    (z, *_) = find_zones(risk, ZoneParams(radius_px=5))
    d = z.to_dict()
    assert list(d) == ["x", "y", "radius_px", "radius_m", "score", "reasons"]
    assert isinstance(d["x"], int) and isinstance(d["y"], int)
    assert d["reasons"][-1]["kind"] == "mean_risk"
    json.dumps(d)


def test_stride_keeps_guarantees():
    rng = np.random.default_rng(3)
    risk = np.zeros((300, 500), np.uint8)
    for _ in range(30):
        y, x = rng.integers(0, 300), rng.integers(0, 500)
        risk[y:y + 6, x:x + 6] = rng.integers(3, 6)
    params = ZoneParams(radius_px=8, stride=5, top_n=8)
    zones = find_zones(risk, params)
    assert zones and all(z.x % 5 == 2 and z.y % 5 == 2 for z in zones)
    assert_valid(risk, zones, params)
    assert search_info(ZoneParams(radius_px=8), (4000, 6000))["stride_px"] == 10


@pytest.mark.parametrize("kw, msg", [
    ({}, "radius_px and/or radius_m"),
    ({"radius_px": -1}, "radius_px"),
    ({"radius_px": float("nan")}, "radius_px"),
    ({"radius_px": 5, "max_level": 0}, "max_level"),
    ({"radius_px": 5, "max_level": 7}, "max_level"),
    ({"radius_px": 5, "max_level": 2.5}, "max_level"),
    ({"radius_px": 5, "buffers_px": {9: 3}}, "buffers_px level"),
    ({"radius_px": 5, "buffers_px": {3: -1}}, r"buffers_px\[3\]"),
    ({"radius_px": 5, "buffers_px": [1, 2]}, "mapping"),
    ({"radius_px": 5, "top_n": -1}, "top_n"),
    ({"radius_px": 5, "confidence_threshold": 2}, "confidence_threshold"),
    ({"radius_px": 5, "weights": {"risk": -1}}, "weights.risk"),
    ({"radius_px": 5, "weights": {"speed": 1}}, "unknown score weights: speed"),
    ({"radius_px": 5, "stride": 0}, "stride"),
    ({"radius_px": 5, "hazard_scale_px": 0}, "hazard_scale_px"),
    ({"radius_px": 5, "border_forbidden": "no"}, "border_forbidden"),
])
def test_params_validation(kw, msg):
    with pytest.raises(ValueError, match=msg):
        ZoneParams(**kw)


def test_bad_maps():
    p = ZoneParams(radius_px=2)
    with pytest.raises(ValueError, match="2-D"):
        find_zones(np.zeros((4, 4, 3), np.uint8), p)
    with pytest.raises(ValueError, match="integer"):
        find_zones(np.zeros((4, 4), np.float32), p)
    assert ZoneParams(radius_px=2, buffers_px={"5": 3}).buffers_px == {5: 3.0}  # JSON keys


def test_zone_hits_on_crafted_truth():
    truth = np.zeros((100, 100), np.uint8)
    truth[20, 25] = 5  # inside zone 1 (centre 20,20 r 5)
    truth[50, 56] = 4  # touches zone 2 (centre 50,50 r 5): 6 px = r + 1
    truth[80, 88] = 3  # 8 px from zone 3: clear
    truth[80, 80] = 255  # unknown truth never counts
    classes = np.zeros((100, 100), np.uint8)
    classes[20, 25], classes[50, 56] = 15, 17
    zones = [Zone(20, 20, 5.0, None, 0.1, 0.0, None), {"x": 50, "y": 50, "radius_px": 5.0},
             Zone(80, 80, 5.0, None, 0.3, 0.0, None)]
    out = zone_hits(zones, truth, k=3, class_map=classes)
    assert out["top1"] == {"zones": 1, "hits": 1, "share": 1.0}
    assert out["top5"]["zones"] == 3 and out["top5"]["hits"] == 2 and out["top5"]["share"] == pytest.approx(2 / 3)
    assert [z["levels"] for z in out["zones"]] == [[5], [4], []]
    assert [z["class_ids"] for z in out["zones"]] == [[15], [17], []]
    assert zone_hits(zones, truth, k=5)["top5"]["hits"] == 1
    assert zone_hits(zones, truth, k=3, margin_px=0)["top5"]["hits"] == 1
    assert zone_hits([], truth, k=3)["top1"] == {"zones": 0, "hits": 0, "share": None}
    # proposals from find_zones on the truth itself never hit
    found = find_zones(truth, ZoneParams(radius_px=5, max_level=3))
    assert zone_hits(found, truth, k=3, margin_px=0)["top5"]["hits"] == 0


def test_no_zone_reason_names_the_limit_that_rules_zones_out():
    from app.risk.scale import GroundScale
    from app.risk.zones import no_zone_reason

    risk = np.zeros((300, 450), np.uint8)  # 0.1 m/px: a 45 m x 30 m image of open ground
    scale = GroundScale(0.1, "test")
    assert no_zone_reason(risk, ZoneParams(radius_m=5), scale) is None
    why = no_zone_reason(risk, ZoneParams(radius_m=500), scale)
    assert why.startswith("the radius 5000 px (500.0 m) does not fit inside the image (450 x 300 px)")
    crowded = risk.copy()
    crowded[::40, :] = 3  # level-3 lines every 4 m: open strips ~3.9 m wide
    why = no_zone_reason(crowded, ZoneParams(radius_m=3, max_level=2, buffers_px={}), scale)
    assert why.startswith("no place is 30 px (3.0 m) from every pixel of level 2 or higher")
    person = risk.copy()
    person[150, 225] = 5
    why = no_zone_reason(person, ZoneParams(radius_m=2, buffers_m={5: 40}), scale)
    assert why.startswith("the buffer of 400 px (40.0 m) around level 5 and higher")
