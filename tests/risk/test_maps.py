"""Risk maps: table lookup, safety-margin dilation, level and class shares."""

from __future__ import annotations

import numpy as np
import pytest

from app.risk.maps import buffer_levels, class_shares, level_shares, risk_map
from app.risk.tables import RiskTable, default_table
from app.risk.taxonomy import IGNORE_INDEX, NUM_CLASSES, NUM_LEVELS


def dilate_levels(risk: np.ndarray, min_level: int, radius_px: int) -> np.ndarray:
    """The paper's margin: every level >= ``min_level`` grown by the same disc (one radius for all)."""
    return buffer_levels(risk, {level: radius_px for level in range(min_level, NUM_LEVELS)})


def _euclidean_disc(radius: int) -> np.ndarray:
    """Pixels whose centre lies within ``radius`` of the centre pixel: dx^2 + dy^2 <= r^2."""
    yy, xx = np.mgrid[-radius : radius + 1, -radius : radius + 1]
    return (xx * xx + yy * yy <= radius * radius).astype(np.uint8)


# --------------------------------------------------------------------------------------------- risk_map


def test_risk_map_default_table_by_hand():
    # grass(3)->0, paved-area(1)->1, roof(9)->2, water(5)->3, car(17)->4, person(15)->5, 255 stays 255
    ids = np.array([[3, 1, 9], [5, 17, 15], [255, 0, 23]], dtype=np.uint8)
    expected = np.array([[0, 1, 2], [3, 4, 5], [255, 0, 4]], dtype=np.uint8)
    out = risk_map(ids, default_table())
    assert out.dtype == np.uint8
    np.testing.assert_array_equal(out, expected)


def test_risk_map_custom_table_and_unknown_ids():
    # every class at level (id % 6); ids outside 0..23 (not only 255) map to 255
    table = RiskTable("mod6", 1, tuple(i % 6 for i in range(NUM_CLASSES)))
    ids = np.array([[0, 7, 13, 23], [24, 100, 254, 255]], dtype=np.uint8)
    # 0%6=0, 7%6=1, 13%6=1, 23%6=5
    np.testing.assert_array_equal(risk_map(ids, table), [[0, 1, 1, 5], [255, 255, 255, 255]])


def test_risk_map_keeps_shape():
    ids = np.random.default_rng(0).integers(0, NUM_CLASSES, (7, 11, 2)).astype(np.uint8)
    out = risk_map(ids, default_table())
    assert out.shape == ids.shape
    lut = np.array(default_table().levels)
    np.testing.assert_array_equal(out, lut[ids])


# --------------------------------------------------------------------------------------------- dilate_levels


def test_radius_zero_is_identity_and_a_copy():
    risk = np.random.default_rng(1).integers(0, 6, (9, 9)).astype(np.uint8)
    risk[0, 0] = 255
    out = dilate_levels(risk, 0, 0)
    np.testing.assert_array_equal(out, risk)
    out[1, 1] = 99
    assert risk[1, 1] != 99  # a copy, not a view


def test_radius_one_single_pixel_becomes_a_plus():
    # a disc of radius 1 on the pixel grid is the centre and its 4 neighbours
    risk = np.zeros((5, 5), dtype=np.uint8)
    risk[2, 2] = 5
    expected = np.zeros((5, 5), dtype=np.uint8)
    expected[1:4, 2] = 5
    expected[2, 1:4] = 5
    np.testing.assert_array_equal(dilate_levels(risk, 3, 1), expected)


def test_radius_two_single_pixel_becomes_a_disc():
    # Pixels within Euclidean distance 2 of the person pixel (13 of them):
    #   . . 5 . .
    #   . 5 5 5 .
    #   5 5 5 5 5
    #   . 5 5 5 .
    #   . . 5 . .
    # (2, 1) and (1, 2) are both sqrt(5) > 2 away, so neither may be raised.
    risk = np.zeros((9, 9), dtype=np.uint8)
    risk[4, 4] = 5
    out = dilate_levels(risk, 4, 2)
    expected = np.zeros((9, 9), dtype=np.uint8)
    expected[2:7, 2:7] = 5 * _euclidean_disc(2)
    np.testing.assert_array_equal(out, expected)


@pytest.mark.parametrize("radius", [3])
def test_dilation_is_isotropic(radius):
    # A disc is symmetric under a 90 degree turn: dilating the transposed map must give the transposed result.
    rng = np.random.default_rng(radius)
    risk = np.zeros((31, 31), dtype=np.uint8)
    risk[rng.integers(0, 31, 6), rng.integers(0, 31, 6)] = 5
    out = dilate_levels(risk, 4, radius)
    np.testing.assert_array_equal(dilate_levels(risk.T.copy(), 4, radius), out.T)


def test_dilation_never_reaches_beyond_radius():
    # Every raised pixel must lie within radius_px (Euclidean) of an original pixel of that level.
    r = 3
    risk = np.zeros((15, 15), dtype=np.uint8)
    risk[7, 7] = 5
    out = dilate_levels(risk, 5, r)
    ys, xs = np.nonzero(out == 5)
    assert ((ys - 7) ** 2 + (xs - 7) ** 2 <= r * r).all()
    # and every pixel within the radius was raised
    yy, xx = np.mgrid[0:15, 0:15]
    assert (out[(yy - 7) ** 2 + (xx - 7) ** 2 <= r * r] == 5).all()


def test_higher_level_wins_in_overlap():
    # a car (4) and a person (5) two pixels apart on a row of grass, radius 1:
    #   before: 0 0 4 0 5 0 0
    #   car grows over cols 1..3, person over cols 3..5; col 3 is claimed by both -> 5
    risk = np.zeros((3, 7), dtype=np.uint8)
    risk[1, 2] = 4
    risk[1, 4] = 5
    out = dilate_levels(risk, 0, 1)
    np.testing.assert_array_equal(out[1], [0, 4, 4, 5, 5, 5, 0])
    # the plus-shaped discs reach the rows above and below only in the centre column of each
    np.testing.assert_array_equal(out[0], [0, 0, 4, 0, 5, 0, 0])
    np.testing.assert_array_equal(out[2], [0, 0, 4, 0, 5, 0, 0])


def test_lower_level_does_not_overwrite_higher_original():
    # a level-3 pixel next to an original level-5 pixel: the 5 stays 5
    risk = np.array([[3, 5, 0]], dtype=np.uint8)
    out = dilate_levels(risk, 0, 1)
    # 5 grows to cols 0..2 (raises 3 -> 5 at col 0, 0 -> 5 at col 2); 3 grows to col 1 which is already 5
    np.testing.assert_array_equal(out, [[5, 5, 5]])


def test_pixels_never_decrease_random():
    rng = np.random.default_rng(7)
    risk = rng.choice(np.array([0, 0, 0, 0, 1, 2, 3, 4, 5, 255], dtype=np.uint8), size=(40, 50))
    for min_level in range(NUM_LEVELS):
        for radius in (1, 2, 4):
            out = dilate_levels(risk, min_level, radius)
            valid = risk != IGNORE_INDEX
            assert (out[valid] >= risk[valid]).all()
            assert (out[~valid] == IGNORE_INDEX).all()  # ignore pixels stay ignore
            assert set(np.unique(out[valid])) <= set(range(NUM_LEVELS))


def test_min_level_respected():
    # level 3 at col 1, level 5 at col 5; min_level 4: only the 5 grows
    risk = np.zeros((1, 8), dtype=np.uint8)
    risk[0, 1] = 3
    risk[0, 5] = 5
    out = dilate_levels(risk, 4, 1)
    np.testing.assert_array_equal(out[0], [0, 3, 0, 0, 5, 5, 5, 0])
    # min_level 3: both grow
    out = dilate_levels(risk, 3, 1)
    np.testing.assert_array_equal(out[0], [3, 3, 3, 0, 5, 5, 5, 0])
    # min_level 5 with only a level-4 car: nothing changes
    car = np.zeros((5, 5), dtype=np.uint8)
    car[2, 2] = 4
    np.testing.assert_array_equal(dilate_levels(car, 5, 2), car)


def test_ignore_pixels_are_not_raised_but_margin_passes_them():
    # 5 at col 0, 255 at col 1, 0 at col 2; radius 2 -> col 1 stays 255, col 2 becomes 5
    risk = np.array([[5, 255, 0, 0]], dtype=np.uint8)
    np.testing.assert_array_equal(dilate_levels(risk, 0, 2), [[5, 255, 5, 0]])


def test_dilate_does_not_modify_input():
    risk = np.zeros((5, 5), dtype=np.uint8)
    risk[2, 2] = 5
    before = risk.copy()
    dilate_levels(risk, 0, 2)
    np.testing.assert_array_equal(risk, before)


# --------------------------------------------------------------------------------------------- shares


def test_level_shares_by_hand():
    # 8 labelled pixels: four 0, two 1, one 3, one 5; two 255 ignored
    risk = np.array([[0, 0, 0, 0, 1], [1, 3, 5, 255, 255]], dtype=np.uint8)
    shares = level_shares(risk)
    assert shares == pytest.approx([4 / 8, 2 / 8, 0.0, 1 / 8, 0.0, 1 / 8])
    assert len(shares) == NUM_LEVELS
    assert sum(shares) == pytest.approx(1.0)


def test_level_shares_all_ignored():
    assert level_shares(np.full((3, 3), 255, dtype=np.uint8)) == [0.0] * NUM_LEVELS


def test_class_shares_by_hand():
    # 5 labelled pixels: grass x3, person x1, conflicting x1; 255 ignored
    ids = np.array([[3, 3, 3], [15, 23, 255]], dtype=np.uint8)
    shares = class_shares(ids)
    assert len(shares) == NUM_CLASSES
    expected = [0.0] * NUM_CLASSES
    expected[3], expected[15], expected[23] = 3 / 5, 1 / 5, 1 / 5
    assert shares == pytest.approx(expected)
    assert sum(shares) == pytest.approx(1.0)


def test_class_shares_all_ignored():
    assert class_shares(np.full((2, 2), 255, dtype=np.uint8)) == [0.0] * NUM_CLASSES


def test_shares_sum_to_one_random():
    rng = np.random.default_rng(3)
    ids = rng.integers(0, NUM_CLASSES, (64, 80)).astype(np.uint8)
    ids[rng.random(ids.shape) < 0.2] = 255
    cs = class_shares(ids)
    assert sum(cs) == pytest.approx(1.0)
    valid = ids[ids != 255]
    assert cs[5] == pytest.approx((valid == 5).mean())
    ls = level_shares(risk_map(ids, default_table()))
    assert sum(ls) == pytest.approx(1.0)
    # level shares = class shares summed per level
    levels = default_table().levels
    for lv in range(NUM_LEVELS):
        assert ls[lv] == pytest.approx(sum(s for s, L in zip(cs, levels) if L == lv))


def test_buffer_levels_grows_each_level_by_its_own_radius_and_higher_wins():
    from app.risk.buffers import DEFAULT, NONE
    from app.risk.maps import buffer_levels

    risk = np.zeros((61, 61), np.uint8)
    risk[30, 30] = 5  # a person
    risk[30, 40] = 4  # a car 10 px away
    risk[0, :] = IGNORE_INDEX
    out = buffer_levels(risk, {5: 6, 4: 3})
    yy, xx = np.mgrid[0:61, 0:61]
    person_disc = (yy - 30) ** 2 + (xx - 30) ** 2 <= 36
    assert (out[person_disc] == 5).all() and (out[~person_disc] != 5).all()
    car_disc = ((yy - 30) ** 2 + (xx - 40) ** 2 <= 9) & ~person_disc
    assert (out[car_disc] == 4).all() and int((out == 4).sum()) == int(car_disc.sum())
    assert (out[0] == IGNORE_INDEX).all() and (out >= risk).all()
    assert np.array_equal(buffer_levels(risk, {}), risk)
    assert DEFAULT.radii_px(0.05) == {5: 40.0, 4: 20.0} and DEFAULT.radii_px(None) == {5: 16.0, 4: 8.0}
    assert NONE.radii_px(0.05) == {} and NONE.describe(None) == "no safety buffers"
