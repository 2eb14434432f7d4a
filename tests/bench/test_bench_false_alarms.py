"""Smoke test of bench/false_alarms.py (issue 33, item 3) on one NEON image of the deepforest wheel and one frame of
the shared video: it runs, writes its JSON (led by its command) and plot, the crown regions and hand-counted cars
are the ones of their files, and the raising design paints at least the shipped design's level 5. And the box
file itself: boxes inside the frame, on frames of the video."""

from __future__ import annotations

import json
import shlex
import zipfile

import numpy as np
import pytest

from app.risk.decision import UNCERTAIN_BASE
from app.training.neon_wheel import licence, samples
from bench import false_alarms
from tests.conftest import SHARED, need_shared, need_wheel

VIDEO = SHARED / "data" / "video" / "nadir_junction.mp4"


def test_the_hand_counted_car_boxes_lie_in_frames_of_the_video():
    data = json.loads(false_alarms.CARS.read_text())
    w, h = data["frame_size"]
    assert data["counted_by"] and data["how"] and len(data["frames"]) == 3
    for frame in data["frames"]:
        assert frame["cars"] == len(frame["boxes"]) >= 30
        assert frame["t_s"] == pytest.approx(frame["frame"] / 25)
        for x0, y0, x1, y1 in frame["boxes"]:
            assert 0 <= x0 < x1 <= w and 0 <= y0 < y1 <= h and x1 - x0 <= 40 and y1 - y0 <= 12
    assert false_alarms.load_cars() == {f["frame"]: f["boxes"] for f in data["frames"]}


def test_a_car_is_found_when_half_its_box_is_treated_as_level_4_or_more_uncertain_included():
    levels = np.zeros((10, 20), np.uint8)
    levels[2:4, 0:4] = 4  # box A: 8 of 16 pixels at 4
    levels[2:4, 10:13] = UNCERTAIN_BASE + 5  # box B: 6 of 16 uncertain, treat as 5
    levels[2:6, 16:20] = UNCERTAIN_BASE + 3  # box C: uncertain, treat as 3 only
    boxes = [[0, 2, 4, 6], [10, 2, 14, 6], [16, 2, 20, 6]]
    assert false_alarms.found(levels, boxes) == [True, False, False]
    levels[4, 10:12] = 5
    assert false_alarms.found(levels, boxes) == [True, True, False]
    road = false_alarms.road_off_cars(levels.shape, boxes)
    assert road.sum() == 4 * 20 - 3 * 16 and not road[:2].any() and not road[6:].any() and road[3, 6]


def test_the_wheel_gives_neon_images_with_their_crowns_and_says_its_licence():
    wheel = need_wheel()
    with zipfile.ZipFile(wheel) as z:
        xml = z.read("deepforest/data/OSBS_029.xml").decode()
    (s,) = samples(wheel, ["OSBS_029"])
    assert s.rgb.shape == (400, 400, 3) and len(s.crowns) == xml.count("<object>") == 61
    mask = s.crown_mask()
    x0, y0, x1, y1 = s.crowns[0]
    assert mask[y0:y1, x0:x1].all() and 0.3 < mask.mean() < 0.8
    (bare,) = samples(wheel, ["SOAP_031"])
    assert bare.crowns is None and bare.crown_mask() is None
    info = licence(wheel)
    assert info["license"] == "MIT" and info["license_files"]["LICENSE"][0] == "MIT License"


@pytest.mark.video
def test_false_alarm_bench_on_one_neon_image_and_one_video_frame(tmp_path):
    need_wheel()
    need_shared(VIDEO)
    out, png = tmp_path / "fa.json", tmp_path / "fa.png"
    assert false_alarms.main(["--neon", "OSBS_029", "--frames", "0", "--threads", "2", "--json", str(out),
                              "--plot", str(png)]) == 0
    result = json.loads(out.read_text())
    assert next(iter(result)) == "command"
    assert shlex.split(result["command"])[:4] == ["python", "bench/false_alarms.py", "--neon", "OSBS_029"]
    assert result["rules"]["shipped"]["style"] == "uncertain" and result["rules"]["raised"]["style"] == "raise"
    neon = {(r["mode"], r["design"]): r for r in result["neon"]["summary"]}
    assert set(neon) == {(m, d) for m in ("no-gsd", "gsd 10 cm") for d in ("shipped", "raised", "specks")}
    assert result["rules"]["specks"]["min_area_m2"] == false_alarms.SPECK_M2
    for (mode, _), r in neon.items():
        assert r["images"] == 1 and r["crowns"]["pixels"] + r["off"]["pixels"] == r["all"]["pixels"] == 160_000
        pooled = (r["crowns"]["level5"] * r["crowns"]["pixels"] + r["off"]["level5"] * r["off"]["pixels"]) / 160_000
        assert r["all"]["level5"] == pytest.approx(pooled)
        assert r["level5_target_met"] == (r["all"]["level5"] <= 0.03)
        assert r["all"]["level5"] <= neon[(mode, "raised")]["all"]["level5"]  # raising paints a superset
        assert r["expected_people"] == neon[(mode, "raised")]["expected_people"]  # from P(person), not the rule
        assert neon[(mode, "specks")]["all"]["level5"] <= neon[(mode, "shipped")]["all"]["level5"]  # fewer seeds
        assert neon[(mode, "specks")]["all"]["treated_high"] <= neon[(mode, "shipped")]["all"]["treated_high"]
        assert 0 <= r["expected_from_weak_cells"] <= 1
    assert neon[("no-gsd", "raised")]["all"]["uncertain"] == 0  # the raising rule marks nothing uncertain
    assert [r["crown_boxes"] for r in result["neon"]["images"]] == [61] * 6
    frames = result["video"]["frames"]
    assert {r["frame"] for r in frames} == {0} and len(frames) == 6
    cars = {(r["mode"], r["design"]): r for r in result["video"]["summary"]}
    for (mode, _), r in cars.items():
        assert r["cars"] == 47 and 0 <= r["cars_found_unbuffered"] <= r["cars_found"] <= 1
        assert r["mean_level5"] <= cars[(mode, "raised")]["mean_level5"]
        assert r["road_off_cars"]["pixels"] > 0 and 0 <= r["road_off_cars"]["treated_high"] <= 1
    assert png.stat().st_size > 1000
