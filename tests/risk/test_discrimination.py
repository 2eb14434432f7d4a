"""The discriminating map (issue 33) on crafted arrays: uncertain pixels, buffers around probable hazards only,
zones on confidently safe ground, expected people counts; and the bench on two val images."""

from __future__ import annotations

import json
import os
from pathlib import Path

import cv2
import numpy as np
import pytest

from app.risk.decision import (
    ARGMAX,
    UNCERTAIN_BASE,
    DecisionRule,
    DecisionRuleError,
    decide,
    default_rule,
    effective_levels,
    parse_rule,
    raised_rule,
    tail_probabilities,
    uncertain_mask,
)
from app.risk.density import FOOTPRINT_RANGE_M2, PERSON_FOOTPRINT_M2, expected_people
from app.risk.maps import buffer_levels, drawn_levels, level_shares, uncertain_share, within
from app.risk.render import HATCH_RGB, colorize_levels
from app.risk.tables import default_table
from app.risk.taxonomy import LEVELS, NUM_CLASSES, PERSON_CLASS_ID
from app.risk.zone_params import ZoneParams
from app.risk.zones import find_zones, no_zone_reason

GRASS, CAR = 3, 17
SHARED = Path(__file__).resolve().parents[3] / "shared" / "data" / "sdd"


def _probs(h: int, w: int) -> np.ndarray:
    p = np.zeros((NUM_CLASSES, h, w), np.float32)
    p[GRASS] = 1.0
    return p


def _set(p: np.ndarray, ys: slice, xs: slice, person: float) -> None:
    p[GRASS, ys, xs], p[PERSON_CLASS_ID, ys, xs] = 1.0 - person, person


def test_a_raised_pixel_is_uncertain_and_grows_no_buffer_a_probable_person_does():
    table, rule = default_table(), DecisionRule("t", 1, {4: 0.05, 5: 0.05}, style="uncertain")
    p = _probs(40, 40)
    _set(p, slice(5, 7), slice(5, 7), 0.2)  # 20 % person: argmax grass, the rule would raise it to 5
    _set(p, slice(30, 32), slice(30, 32), 0.9)  # a probable person
    ids = np.argmax(p, axis=0).astype(np.uint8)
    drawn = drawn_levels(ids, table, tail_probabilities(p, table), rule, {5: 4.0})
    assert (drawn[5:7, 5:7] == UNCERTAIN_BASE + 5).all()  # uncertain, treat as 5; not painted level 5
    assert (drawn[0:4, 0:12] == 0).all() and (drawn[8:12, 0:12] == 0).all()  # no buffer around the doubt
    assert (drawn[26:36, 30:32] == 5).all()  # the probable person grown by 4 px
    raised = drawn_levels(ids, table, tail_probabilities(p, table), raised_rule(), {5: 4.0})
    assert (raised[1:11, 5:7] == 5).all()  # today's behaviour, still selectable: raised and buffered
    assert np.array_equal(effective_levels(drawn[5:7, 5:7]), raised[5:7, 5:7])  # hazard misses as before


def test_an_argmax_hazard_below_the_probable_threshold_is_uncertain_too():
    table = default_table()
    rule = DecisionRule("t", 1, {4: 0.05, 5: 0.05}, style="uncertain", probable=0.5)
    p = _probs(4, 4)
    p[:, 0, 0] = 0.0
    p[PERSON_CLASS_ID, 0, 0], p[GRASS, 0, 0], p[CAR, 0, 0] = 0.4, 0.3, 0.3  # argmax person at 40 %
    _set(p, slice(3, 4), slice(3, 4), 0.8)
    drawn = decide(table.lut()[np.argmax(p, axis=0)], tail_probabilities(p, table), rule)
    assert drawn[0, 0] == UNCERTAIN_BASE + 5 and drawn[3, 3] == 5
    grown = buffer_levels(drawn, {5: 2.0})
    assert grown[3, 1] == 5 and grown[1, 3] == 5  # grown from the probable one at (3, 3) ...
    assert grown[1, 0] == 0 and grown[0, 1] == 0  # ... not from the uncertain one at (0, 0)


def test_a_per_level_probable_lets_a_vehicle_grow_its_buffer_at_a_lower_confidence_people_unchanged():
    table = default_table()
    one = DecisionRule("t", 1, {4: 0.05, 5: 0.05}, style="uncertain", probable=0.8)
    per = parse_rule({**one.to_dict(), "probable": {"4": 0.5, "5": 0.8}})
    p = _probs(12, 12)
    p[GRASS, 2, 2], p[CAR, 2, 2] = 0.4, 0.6  # argmax car (level 4) at P(level >= 4) = 0.6
    p[GRASS, 9, 9], p[PERSON_CLASS_ID, 9, 9] = 0.4, 0.6  # argmax person (level 5) at 0.6
    _set(p, slice(5, 6), slice(9, 10), 0.9)  # a probable person
    argmax, tails = table.lut()[np.argmax(p, axis=0)], tail_probabilities(p, table)
    under_one, under_per = decide(argmax, tails, one), decide(argmax, tails, per)
    assert under_one[2, 2] == UNCERTAIN_BASE + 4 and under_per[2, 2] == 4  # probable under {"4": 0.5} only
    assert under_one[9, 9] == under_per[9, 9] == UNCERTAIN_BASE + 5 and under_per[5, 9] == 5
    assert np.array_equal(under_one == 5, under_per == 5)  # level 5 unchanged
    assert np.array_equal(effective_levels(under_one), effective_levels(under_per))  # hazard misses unchanged
    grown = buffer_levels(under_per, {4: 1.0, 5: 1.0})
    assert grown[2, 3] == 4 and buffer_levels(under_one, {4: 1.0, 5: 1.0})[2, 3] == 0  # the car's buffer
    assert per.probable_at(4) == 0.5 and per.probable_at(5) == 0.8 and one.probable_at(4) == 0.8
    assert parse_rule(per.to_dict()) == per and hash(parse_rule(per.to_dict())) == hash(per) != hash(one)
    assert json.loads(json.dumps(per.to_dict()))["probable"] == {"4": 0.5, "5": 0.8}
    assert "P(level>=4)<0.5" in per.label() and "P(level>=5)<0.8" in per.label()
    only4 = parse_rule({**one.to_dict(), "probable": {"4": 0.5}})  # a level left out: every argmax pixel probable
    assert only4.probable_at(5) is None and decide(argmax, tails, only4)[9, 9] == 5


@pytest.mark.parametrize(("probable", "message"), [
    ({"3": 0.5}, "no threshold for that level"), ({"9": 0.5}, "levels 1..5"), ({"4": 0}, r"in \(0, 1\]"),
    ({"4": "high"}, "map levels to numbers"), ("high", "a number or a mapping"), (1.5, r"in \(0, 1\]"),
    (True, "a number or a mapping")])
def test_a_bad_probable_is_refused_with_a_clear_message(probable, message):
    with pytest.raises(DecisionRuleError, match=message):
        parse_rule({"name": "x", "version": 1, "style": "uncertain", "thresholds": {"4": 0.05, "5": 0.05},
                    "probable": probable})


def test_a_probable_speck_below_the_min_area_is_uncertain_and_grows_no_buffer():
    table, rule = default_table(), default_rule()
    p = _probs(60, 60)
    _set(p, slice(5, 7), slice(5, 8), 0.95)  # a confident 2x3 speck: 6 px
    _set(p, slice(40, 44), slice(40, 44), 0.95)  # a confident 4x4 person: 16 px
    ids, tails = np.argmax(p, axis=0).astype(np.uint8), tail_probabilities(p, table)
    plain = drawn_levels(ids, table, tails, rule, {5: 3.0})
    gated = drawn_levels(ids, table, tails, rule, {5: 3.0}, min_areas={5: 10})
    assert (plain[5:7, 5:8] == 5).all() and plain[3, 6] == 5  # without the check: probable and buffered
    assert (gated[5:7, 5:8] == UNCERTAIN_BASE + 5).all() and gated[3, 6] == 0  # a speck: uncertain, no buffer
    assert (gated[37:47, 40:44] == 5).all()  # the 16 px person is probable and grows its 3 px buffer
    assert np.array_equal(gated[30:, 30:], plain[30:, 30:])
    before = drawn_levels(ids, table, tails, rule)
    assert np.array_equal(effective_levels(drawn_levels(ids, table, tails, rule, min_areas={5: 10})),
                          effective_levels(before))  # hazard misses as before: the speck is still treated as 5
    assert np.array_equal(drawn_levels(ids, table, tails, rule, min_areas={5: 6}), before)  # 6 px is no speck


def test_a_buffer_over_an_uncertain_pixel_takes_the_buffer_level_when_higher():
    risk = np.zeros((5, 9), np.uint8)
    risk[2, 0] = 5
    risk[2, 2] = UNCERTAIN_BASE + 4
    risk[2, 8] = UNCERTAIN_BASE + 5
    out = buffer_levels(risk, {5: 2.0})
    assert out[2, 2] == 5 and out[2, 8] == UNCERTAIN_BASE + 5 and out[2, 6] == 0


def test_shares_count_uncertain_pixels_in_no_level():
    risk = np.array([[0, 5, UNCERTAIN_BASE + 5, 255]], np.uint8)
    assert level_shares(risk) == [1 / 3, 0, 0, 0, 0, 1 / 3]
    assert uncertain_share(risk) == pytest.approx(1 / 3)
    assert uncertain_mask(risk).tolist() == [[False, False, True, False]]


def test_within_is_the_exact_disc_dilation():
    rng = np.random.default_rng(3)
    for r in (1, 3, 11, 40):
        m = rng.random((120, 150)) < 0.002
        yy, xx = np.ogrid[-r:r + 1, -r:r + 1]
        disc = (xx * xx + yy * yy <= r * r).astype(np.uint8)
        assert np.array_equal(within(m, r), cv2.dilate(m.astype(np.uint8), disc).astype(bool))


def test_uncertain_pixels_are_hatched_in_the_colour_of_their_level():
    risk = np.full((8, 8), UNCERTAIN_BASE + 5, np.uint8)
    rgb = colorize_levels(risk)
    colours = {tuple(int(v) for v in c) for c in rgb.reshape(-1, 3)}
    assert colours == {tuple(LEVELS[5].color), HATCH_RGB}
    assert {tuple(int(v) for v in c) for c in colorize_levels(np.full((8, 8), 5, np.uint8)).reshape(-1, 3)} == {
        tuple(LEVELS[5].color)}


def test_the_shipped_rule_marks_uncertain_and_the_raised_rule_is_todays():
    shipped, raised = default_rule(), raised_rule()
    assert shipped.marks_uncertain and not raised.marks_uncertain
    assert shipped.thresholds == raised.thresholds
    assert not ARGMAX.marks_uncertain


def test_expected_people_on_a_synthetic_map_with_known_counts():
    mpp = 0.02  # 2 cm/px: one footprint is PERSON_FOOTPRINT_M2 / 0.0004 px
    side = int(round(np.sqrt(PERSON_FOOTPRINT_M2) / mpp))
    prob = np.zeros((400, 600), np.float32)
    for i in range(3):  # three certain people, each exactly one footprint (to the rounding of ``side``)
        prob[20:20 + side, 20 + i * 120:20 + i * 120 + side] = 1.0
    got = expected_people(prob, prob.shape, mpp)
    assert got.expected == pytest.approx(3 * side * side * mpp ** 2 / PERSON_FOOTPRINT_M2)
    assert got.expected == pytest.approx(3, rel=0.05)
    assert got.low < got.expected < got.high
    assert got.high == pytest.approx(got.person_m2 / FOOTPRINT_RANGE_M2[0])
    assert got.area_km2 == pytest.approx(400 * 600 * mpp ** 2 / 1e6)
    # at a quarter of the resolution the same probabilities give the same count (cells are 16 px each)
    quarter = cv2.resize(prob, (150, 100), interpolation=cv2.INTER_AREA)
    assert expected_people(quarter, prob.shape, mpp).expected == pytest.approx(got.expected, rel=1e-3)
    # doubt is not a person: a 5 % haze over a whole image adds 5 % of its area, not a crowd of raised pixels
    haze = np.full((100, 150), 0.05, np.float32)
    assert expected_people(haze, (400, 600), mpp).person_m2 == pytest.approx(0.05 * 400 * 600 * mpp ** 2, rel=1e-4)


def test_a_zone_is_found_on_the_one_clear_disc_and_doubt_takes_it_away():
    risk = np.full((60, 120), 3, np.uint8)  # trees everywhere ...
    yy, xx = np.ogrid[:60, :120]
    risk[(xx - 90) ** 2 + (yy - 30) ** 2 <= 15 ** 2] = 0  # ... but one clear disc of grass
    params = ZoneParams(radius_px=8, buffers_px={}, top_n=3, max_doubt=0.2)
    zones = find_zones(risk, params)
    assert zones and all((z.x - 90) ** 2 + (z.y - 30) ** 2 <= 7 ** 2 for z in zones)
    doubt = np.zeros((60, 120), np.float32)
    doubt[25:35, 85:95] = 0.3  # the disc's centre is in doubt (P(level >= 2) = 0.3)
    assert find_zones(risk, params, doubt=doubt) == []
    assert "in doubt" in no_zone_reason(risk, params, doubt=doubt)
    assert find_zones(risk, ZoneParams(radius_px=8, buffers_px={}, max_doubt=0.5), doubt=doubt)
    risk[30, 90] = UNCERTAIN_BASE + 5  # an uncertain pixel inside the disc: no zone there either
    assert find_zones(risk, params) == []


def test_zones_keep_their_clearance_from_probable_hazards_only():
    risk = np.zeros((40, 80), np.uint8)
    risk[20, 2] = 5  # a probable person on the left, an uncertain one on the right
    risk[20, 60] = UNCERTAIN_BASE + 5
    params = ZoneParams(radius_px=5, buffers_px={5: 30}, top_n=5, min_separation_px=1)
    zones = find_zones(risk, params)
    assert zones  # every centre clear of the person lies within 35 px of the uncertain pixel: it grew no buffer
    assert all(np.hypot(z.x - 2, z.y - 20) > 35 for z in zones)  # radius + the clearance from the person
    assert all(5 < np.hypot(z.x - 60, z.y - 20) < 35 for z in zones)  # the uncertain pixel only stays off the disc
    risk[20, 60] = 5
    assert find_zones(risk, params) == []  # had it been probable, its clearance would leave no place


@pytest.mark.skipif(not SHARED.exists() and not os.environ.get("CI"), reason="needs ../shared/data/sdd")
def test_the_bench_on_two_val_images(tmp_path):
    from bench.discrimination import main

    out = tmp_path / "d.json"
    assert main(["--data", str(SHARED), "--limit", "2", "--quick", "--json", str(out), "--plot",
                 str(tmp_path / "d.png")]) == 0
    result = json.loads(out.read_text())
    rows = {(r["mode"], r["design"]): r for r in result["rows"]}  # --quick: one row per design and mode
    assert {m for m, _ in rows} == {"gsd", "no-gsd"} and len(rows) == len(result["rows"])
    assert rows[("gsd", "shipped")]["probable"] == default_rule().to_dict()["probable"]  # JSON form, per level too
    for mode in ("gsd", "no-gsd"):
        shipped, raised = rows[(mode, "uncertain")], rows[(mode, "raised")]
        assert [(r["threshold"], r["probable"], r["max_doubt"]) for r in (shipped, raised)] == [(0.05, None, None)] * 2
        assert shipped["high_called_safe"] == raised["high_called_safe"]  # hazard misses measured as before
        assert shipped["safe_painted_high"] < raised["safe_painted_high"]  # fewer false alarms without buffers
        for key in ("level5_ratio", "safe_false_alarm", "truth_zone_images", "zone_found", "people_expected",
                    "people_painted"):
            assert key in shipped
    assert (tmp_path / "d.png").exists() and (tmp_path / "d_zones.png").exists()
