"""The review priority (app/risk/review.py) on synthetic class probabilities: doubt on people outranks the same
doubt on grass, a corrupted prediction ranks first, and the regions name where the doubt is."""

from __future__ import annotations

import numpy as np
import pytest

from app.risk.decision import ARGMAX, default_rule
from app.risk.review import FLIP_WEIGHT, HIGH_WEIGHT, balanced_order, class_doubt, regions, review_score
from app.risk.tables import default_table

C, H, W = 24, 40, 60
GRASS, PERSON, ROOF = 3, 15, 9  # levels 0, 5, 2 in the paper's table
TABLE = default_table()


def confident(cls_map: np.ndarray, p: float = 0.96) -> np.ndarray:
    probs = np.full((C, H, W), (1 - p) / (C - 1), np.float32)
    np.put_along_axis(probs, cls_map[None], p, axis=0)
    return probs


def blur(probs: np.ndarray, box: tuple[slice, slice], a: int, b: int) -> np.ndarray:
    """Inside ``box``, split the mass between classes a and b (0.5 / 0.45): the model cannot tell them apart."""
    out = probs.copy()
    out[:, box[0], box[1]] = 0.05 / (C - 2)
    out[a, box[0], box[1]] = 0.5
    out[b, box[0], box[1]] = 0.45
    return out


def scene() -> np.ndarray:
    m = np.full((H, W), GRASS, np.int64)
    m[5:15, 40:55] = ROOF
    m[25:30, 10:14] = PERSON
    return m


def test_doubt_on_people_outranks_the_same_doubt_on_grass():
    base = confident(scene())
    person_doubt = blur(base, (slice(24, 31), slice(9, 15)), PERSON, GRASS)
    grass_doubt = blur(base, (slice(30, 37), slice(30, 36)), GRASS, ROOF)
    rule = default_rule()
    s_base, s_person, s_grass = (review_score(p, TABLE, rule) for p in (base, person_doubt, grass_doubt))
    assert s_person.uncertainty == pytest.approx(s_grass.uncertainty, rel=1e-5)  # the same doubt, elsewhere
    assert s_person.score > s_grass.score > s_base.score
    assert s_person.high_share > s_grass.high_share


def test_a_corrupted_prediction_ranks_first():
    rule = default_rule()
    clean = [confident(np.roll(scene(), k, axis=1)) for k in range(4)]
    corrupted = clean[2].copy()
    corrupted[:, 20:35, 5:25] = 1.0 / C  # no idea at all over a region holding a person
    scores = [review_score(p, TABLE, rule).score for p in clean[:2] + [corrupted] + clean[3:]]
    assert int(np.argmax(scores)) == 2


def test_neutral_weights_give_the_mean_uncertainty_share():
    probs = confident(np.full((H, W), GRASS, np.int64), p=0.7)  # level 0 everywhere, never raised
    s = review_score(probs, TABLE, ARGMAX)
    assert s.high_share == 0 and s.flip_share == 0
    assert s.score == pytest.approx(s.uncertainty / (1 + HIGH_WEIGHT + FLIP_WEIGHT), rel=1e-6)


def test_the_rule_flipping_a_level_adds_weight():
    probs = confident(np.full((H, W), GRASS, np.int64))
    probs[PERSON, 10:20, 10:20] = 0.2  # below argmax, above the conservative threshold: the rule raises it
    probs[GRASS, 10:20, 10:20] = 0.6
    conservative, argmax = review_score(probs, TABLE, default_rule()), review_score(probs, TABLE, ARGMAX)
    assert conservative.flip_share == pytest.approx(100 / (H * W)) and argmax.flip_share == 0
    assert conservative.score > argmax.score


def test_regions_are_the_hot_parts_biggest_contribution_first():
    cells = np.zeros((H, W), np.float32)
    cells[2:6, 3:7] = 0.5  # 16 cells x 0.5
    cells[20:30, 40:50] = 0.9  # 100 cells x 0.9: the first region
    out = regions(cells)
    assert [r["share"] for r in out] == pytest.approx([90 / 98, 8 / 98], abs=1e-3)
    assert out[0] == {"x": pytest.approx(40 / W, abs=1e-3), "y": pytest.approx(20 / H, abs=1e-3),
                      "w": pytest.approx(10 / W, abs=1e-3), "h": pytest.approx(10 / H, abs=1e-3),
                      "share": pytest.approx(90 / 98, abs=1e-3)}
    assert regions(np.zeros((H, W), np.float32)) == []


def test_regions_say_how_sure_the_model_is_there_and_how_much_is_level_4_5():
    probs = blur(confident(scene()), (slice(24, 31), slice(9, 15)), PERSON, GRASS)  # doubt about the person
    s = review_score(probs, TABLE, default_rule())
    first = s.regions[0]
    assert (first["x"], first["y"], first["w"], first["h"]) == pytest.approx((9 / W, 24 / H, 6 / W, 7 / H), abs=1e-3)
    assert first["confidence"] == pytest.approx(0.5, abs=1e-3)  # 50 % person / 45 % grass on every cell
    assert first["high_share"] == 1.0  # argmax (or the rule) says person: level 5
    assert set(regions(np.ones((H, W), np.float32))[0]) == {"x", "y", "w", "h", "share"}  # the box alone


def test_high_doubt_is_the_doubt_about_possible_people_and_vehicles_alone():
    base = confident(scene())
    person_doubt = blur(base, (slice(24, 31), slice(9, 15)), PERSON, GRASS)
    grass_doubt = blur(base, (slice(30, 37), slice(30, 36)), GRASS, ROOF)
    missed = blur(base, (slice(24, 31), slice(9, 15)), GRASS, PERSON)  # the argmax says grass: a missed person
    rule = default_rule()
    s_base, s_person, s_grass, s_missed = (review_score(p, TABLE, rule) for p in
                                           (base, person_doubt, grass_doubt, missed))
    assert s_person.high_doubt > s_grass.high_doubt
    assert s_missed.high_doubt > s_grass.high_doubt  # counted whatever the argmax calls it
    # by hand: the blurred 7 x 6 box replaces 20 sure person and 22 sure grass cells (4 classes are at level 4-5)
    sure_person, sure_grass = 0.04 * (0.96 + 3 * 0.04 / 23), 0.04 * (4 * 0.04 / 23)
    in_box = 0.5 * (0.5 + 3 * 0.05 / 22)
    assert s_person.high_doubt == pytest.approx(
        s_base.high_doubt + (42 * in_box - 20 * sure_person - 22 * sure_grass) / (H * W), rel=1e-4)
    assert s_grass.to_dict()["high_doubt"] == round(s_grass.high_doubt, 4)


def test_class_doubt_splits_the_uncertainty_over_the_classes():
    probs = np.zeros((24, 2, 2), np.float32)
    probs[0], probs[1] = 0.5, 0.5  # every pixel torn between class 0 and 1: u = 0.5
    probs[:, 0, 0] = 0.0
    probs[15, 0, 0] = 1.0  # one sure person: u = 0
    d = class_doubt(probs)
    assert d.shape == (24,) and d[0] == d[1] == pytest.approx(0.75 * 0.25) and d[15] == 0
    assert d.sum() == pytest.approx((1 - probs.max(axis=0)).mean())
    scored = review_score(probs, TABLE, default_rule())
    assert scored.class_doubt == pytest.approx(tuple(d))
    assert sum(scored.class_doubt) == pytest.approx(scored.uncertainty)
    assert len(scored.to_dict()["class_doubt"]) == 24


def test_balanced_takes_by_score_and_for_class_coverage_in_turn():
    grass, roof = 0, 1
    doubts = np.zeros((5, 2))
    doubts[0, grass], doubts[1, grass], doubts[2, roof], doubts[3, grass], doubts[4, grass] = .30, .28, .05, .01, .2
    safety = [0.1, 0.4, 0.0, 0.3, 0.2]
    assert balanced_order(safety, doubts, 1) == [1]  # the highest score first
    # then the coverage pick: all of the roof's doubt adds more than more grass does
    assert balanced_order(safety, doubts, 2) == [1, 2]
    assert balanced_order(safety, doubts, 3) == [1, 2, 3]  # the next score
    assert balanced_order(safety, doubts, 9) == [1, 2, 3, 0, 4]  # at most every image, each once
    assert balanced_order(safety, doubts) == [1, 2, 3, 0, 4]  # n: all of them
