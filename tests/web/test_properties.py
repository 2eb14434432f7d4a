"""Hypothesis on the pure risk code: table parsing, masks (LUT, dilation, shares) and landing-zone parameters.

Bad input must raise the module's ValueError (RiskTableError is one), never anything else; good input
keeps the invariants (levels in range, dilation never lowers a pixel, shares sum to 1, zones are safe).
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from app.risk import maps, tables, zones
from app.risk.taxonomy import CLASSES, NUM_LEVELS

pytestmark = pytest.mark.fuzz

FAST = settings(max_examples=60, deadline=None)
N = len(CLASSES)
anything = st.recursive(st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=5),
                        lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner,
                                                                                    max_size=4), max_leaves=20)
entry = st.fixed_dictionaries({"class_id": st.integers(-2, N + 2) | st.text(max_size=3),
                               "level": st.integers(-2, NUM_LEVELS + 2) | st.none()})


@FAST
@given(st.lists(entry, max_size=N + 3) | anything)
def test_parse_entries_accepts_or_names_the_problem(data):
    try:
        levels = tables.parse_entries(data)
    except ValueError as exc:
        assert str(exc)
        return
    assert len(levels) == N and all(0 <= lv < NUM_LEVELS for lv in levels)


@FAST
@given(st.permutations(range(N)), st.lists(st.integers(0, NUM_LEVELS - 1), min_size=N, max_size=N))
def test_parse_entries_round_trips_any_order(order, levels):
    assert tables.parse_entries([{"class_id": i, "level": levels[i]} for i in order]) == tuple(levels)


masks = arrays(np.uint8, st.tuples(st.integers(1, 24), st.integers(1, 24)),
               elements=st.sampled_from([*range(N), 255]))


@FAST
@given(masks, st.integers(0, NUM_LEVELS - 1), st.integers(0, 6))
def test_masks_lut_dilation_and_shares(ids, min_level, radius):
    risk = maps.risk_map(ids, tables.default_table())
    assert risk.shape == ids.shape and ((risk < NUM_LEVELS) | (ids == 255)).all() and (risk[ids == 255] == 255).all()
    grown = maps.buffer_levels(np.where(risk == 255, 0, risk).astype(np.uint8),
                               {level: radius for level in range(min_level, NUM_LEVELS)})
    assert grown.shape == risk.shape and (grown >= np.where(risk == 255, 0, risk)).all()
    shares = maps.class_shares(ids)
    assert len(shares) == N and (abs(sum(shares) - 1) < 1e-6 or (ids == 255).all())


params = st.fixed_dictionaries({}, optional={
    "max_level": st.integers(-1, 8) | st.floats(allow_nan=True) | st.text(max_size=2),
    "radius_px": st.none() | st.floats(-5, 40) | st.sampled_from([float("nan"), float("inf")]) | st.integers(-3, 40),
    "top_n": st.integers(-2, 8),
    "confidence_threshold": st.floats(-1, 2) | st.just(float("nan")),
    "stride": st.none() | st.integers(-1, 8),
    "min_separation_px": st.none() | st.floats(-1, 50),
    "buffers_px": st.none() | st.dictionaries(st.integers(-1, 7), st.floats(-1, 20), max_size=3),
})


@FAST
@given(params, arrays(np.uint8, st.tuples(st.integers(4, 40), st.integers(4, 40)), elements=st.integers(0, 5)))
def test_zone_params_validate_and_zones_are_safe(kwargs, risk):
    try:
        p = zones.ZoneParams(**kwargs)
    except (ValueError, TypeError) as exc:
        assert str(exc)
        return
    found = zones.find_zones(risk, p)
    assert len(found) <= p.top_n
    for z in found:
        assert 0 <= z.x < risk.shape[1] + 1 and 0 <= z.y < risk.shape[0] + 1
