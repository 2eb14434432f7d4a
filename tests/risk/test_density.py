"""People density: counting person regions on synthetic masks with known blobs and scale, SORA 2.5 bands at
their edges, the flight summary with the recall correction."""

from __future__ import annotations

import numpy as np
import pytest

from app.risk.density import BANDS, band, count_people, summary
from app.risk.taxonomy import PERSON_CLASS_ID


def test_bands_at_their_edges():
    assert band(0) == "< 5" and band(4.999) == "< 5" and band(5) == "< 50"
    assert band(49.99) == "< 50" and band(50) == "< 500" and band(4_999) == "< 5 000"
    assert band(50_000) == "> 50 000" and band(1e9) == "> 50 000"
    assert [label for _, label in BANDS] == ["< 5", "< 50", "< 500", "< 5 000", "< 50 000"]


def test_people_are_regions_of_at_least_the_minimum_ground_area():
    ids = np.zeros((1000, 1000), np.uint8)  # 0.02 m/px: 20 m x 20 m = 0.0004 km²
    for k in range(7):  # seven people of 0.16 m² (20 x 20 px)
        ids[50 + 120 * k : 70 + 120 * k, 100:120] = PERSON_CLASS_ID
    ids[900:905, 900:905] = PERSON_CLASS_ID  # 0.01 m²: noise, not a person
    ids[600, 600] = PERSON_CLASS_ID
    ids[601, 601] = PERSON_CLASS_ID  # a diagonal pair is one region, and too small
    c = count_people(ids, 0.02)
    assert c.people == 7 and c.min_region_px == 125
    assert c.area_km2 == pytest.approx(0.0004) and c.density_per_km2 == pytest.approx(17_500)
    touching = ids.copy()
    touching[70:170, 100:120] = PERSON_CLASS_ID  # two people merged by a bridge count as one region
    assert count_people(touching, 0.02).people == 6
    with pytest.raises(ValueError):
        count_people(ids, 0)


def test_flight_summary_and_recall_correction():
    ids = np.zeros((500, 500), np.uint8)
    ids[10:40, 10:40] = PERSON_CLASS_ID
    a, b = count_people(ids, 0.04), count_people(np.zeros((500, 500), np.uint8), 0.04)  # 0.0004 km² each
    s = summary([a, b], recall=0.8)
    assert s["people"] == 1 and s["area_km2"] == pytest.approx(0.0008)
    assert s["density_per_km2"] == pytest.approx(1250) and s["band"] == "< 5 000"
    assert s["density_recall_corrected"] == pytest.approx(1562.5) and "authoritative source" in s["warning"]
    assert summary([], None)["density_per_km2"] is None and summary([], None)["band"] is None
