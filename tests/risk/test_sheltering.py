"""SORA 2.5 mitigation evidence, pure parts: M1(A) structure/open shares and the open-air assembly check
(app/risk/sheltering.py), people and vehicles on a class map and over a video's frames (app/risk/observation.py),
and the report's formatting of numbers, field names and a model card's training record."""

from __future__ import annotations

import numpy as np
import pytest

from app.reporting import TEMPLATES, fmt, label
from app.risk import observation, sheltering
from app.risk.taxonomy import CLASS_NAMES, IGNORE_INDEX, LEVELS, PERSON_CLASS_ID
from app.services.reports import training_summary

ROOF, GRASS, CAR, ROAD = (CLASS_NAMES.index(n) for n in ("roof", "grass", "car", "paved-area"))


def test_structure_and_open_shares_of_a_known_mask():
    ids = np.full((100, 200), GRASS, np.uint8)
    ids[:, :50] = ROOF  # 5 000 roof pixels
    ids[:20, 150:] = IGNORE_INDEX  # 1 000 unlabelled: neither structure nor open ground
    ids[50:60, 60:160] = ROAD
    s = sheltering.shelter(ids)
    assert (s.structure_px, s.labelled_px) == (5_000, 19_000)
    assert s.structure_share == pytest.approx(5_000 / 19_000) and s.open_share == pytest.approx(14_000 / 19_000)
    assert sheltering.shelter(np.full((4, 4), IGNORE_INDEX, np.uint8)).structure_share is None
    shares = [0.0] * len(CLASS_NAMES)
    shares[ROOF], shares[GRASS] = 0.25, 0.75
    assert sheltering.structure_share_of(shares) == pytest.approx(0.25)


def test_flight_share_pools_by_ground_area_when_every_map_has_a_scale():
    a = sheltering.Shelter(structure_px=100, labelled_px=100)  # all roof
    b = sheltering.Shelter(structure_px=0, labelled_px=100)  # all open
    by_px = sheltering.pool([a, b])
    assert by_px["weighting"] == "pixels" and by_px["structure_share"] == pytest.approx(0.5)
    assert by_px["structure_m2"] is None
    # b's pixels cover 3x3 = 9 times the ground of a's: 100 m² of roof against 900 m² open
    by_area = sheltering.pool([a, b], [1.0, 3.0])
    assert by_area["weighting"] == "ground area" and by_area["structure_share"] == pytest.approx(0.1)
    assert (by_area["structure_m2"], by_area["open_m2"]) == pytest.approx((100.0, 900.0))
    assert sheltering.pool([a, b], [1.0, None])["weighting"] == "pixels"  # one map without scale: pixels
    assert sheltering.pool([])["structure_share"] is None
    with pytest.raises(ValueError):
        sheltering.pool([a], [1.0, 2.0])


def test_assembly_check_thresholds():
    limit, crowd = sheltering.ASSEMBLY_DENSITY_PER_KM2, sheltering.ASSEMBLY_MIN_PEOPLE
    assert sheltering.assembly(3, 2_000.0) == {"flagged": False, "reasons": [], "assessable": True}
    assert sheltering.assembly(None, None) == {"flagged": False, "reasons": [], "assessable": True}
    assert sheltering.assembly(2.5, None) == {"flagged": False, "reasons": [], "assessable": True}  # expected count
    assert sheltering.assembly(crowd + 0.5, None)["reasons"] == [f"{crowd + 0.5:g} people on one map (≥ {crowd})"]
    assert sheltering.not_assessable("outside") == {"flagged": False, "reasons": [], "assessable": False,
                                                     "why": "outside"}
    assert sheltering.assembly(crowd, None)["flagged"]  # a crowd needs no ground scale
    assert not sheltering.assembly(crowd - 1, limit - 1)["flagged"]
    assert "observed density" in sheltering.assembly(2, limit)["reasons"][0]
    # the model finds half the people: 30 000 observed is 60 000 corrected
    corrected = sheltering.assembly(2, 30_000.0, person_recall=0.5)
    assert corrected["flagged"] and "recall-corrected" in corrected["reasons"][0]
    assert f"{limit:,.0f}" in sheltering.ASSEMBLY_RULE and str(crowd) in sheltering.ASSEMBLY_RULE


def test_people_and_vehicles_counted_as_regions_with_minimum_ground_areas():
    ids = np.full((200, 300), GRASS, np.uint8)
    ids[10:14, 10:14] = PERSON_CLASS_ID  # 16 px = 0.36 m² at 15 cm/px: a person
    ids[50:51, 50:52] = PERSON_CLASS_ID  # 2 px = 0.045 m²: noise below MIN_PERSON_M2
    ids[100:120, 100:110] = CAR  # 200 px = 4.5 m²: a car
    ids[150:155, 200:204] = CAR  # 20 px = 0.45 m²: under the 1 m² of a car
    seen = observation.observe(ids, 0.15)
    assert (seen["people"], seen["cars"], seen["bicycles"]) == (1, 1, 0)
    assert seen["people_share"] == pytest.approx(18 / 60_000) and seen["cars_share"] == pytest.approx(220 / 60_000)
    assert seen["min_region_px"] == {"people": 3, "cars": 45, "bicycles": 9}
    unscaled = observation.observe(ids, None)  # regions of at least MIN_REGION_PX pixels
    assert (unscaled["people"], unscaled["cars"]) == (1, 2)
    assert observation.count_regions(ids, CAR, 1) == 2


def test_timeline_summary_and_plot():
    frames = [{"t_s": 0.0, "max_level": 2, "level_shares": [0.5, 0, 0.5, 0, 0, 0], "people": 0},
              {"t_s": 0.5, "max_level": 5, "level_shares": [0.4, 0, 0.5, 0, 0, 0.1], "people": 2},
              {"t_s": 1.0, "max_level": 5, "level_shares": [0.3, 0, 0.5, 0, 0, 0.2], "people": 3},
              {"t_s": 1.5, "max_level": 3, "level_shares": [0.5, 0, 0.4, 0.1, 0, 0], "people": 0}]
    s = observation.timeline_summary(frames)
    assert (s["frames"], s["max_level"], s["t_max_level"], s["level5_frames"]) == (4, 5, 0.5, 2)
    assert (s["people_frames"], s["people_max"], s["t_first_people"], s["t_last_people"]) == (2, 3, 0.5, 1.0)
    assert s["mean_level_shares"] == pytest.approx([0.425, 0, 0.475, 0.025, 0, 0.075])
    assert observation.timeline_summary([])["max_level"] is None
    png = observation.timeline_png([f["t_s"] for f in frames], [f["max_level"] for f in frames],
                                   [f["level_shares"] for f in frames], [lv.color for lv in LEVELS],
                                   [f["people"] for f in frames], title="t")
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    one = observation.timeline_png([0.0], [1], [[0.5, 0.5, 0, 0, 0, 0]], [lv.color for lv in LEVELS])
    assert one[:4] == b"\x89PNG"


def test_report_formatting_and_training_summary():
    assert fmt(0.0061390817901234565) == "0.006" and fmt(72.0) == "72" and fmt(6.15e-05) == "6.15e-05"
    assert fmt(None) == "n/a" and fmt(True) == "yes" and fmt(3) == "3"
    assert fmt({"epochs": 3, "lr": 0.0003}) == "epochs 3 · learning rate 0.0003"
    assert label("class_miou") == "class mIoU" and label("some_field") == "some field"
    history = [{"epoch": e, "loss": 1 / e, "class_miou": 0.1 * e} for e in (1, 2, 3)]
    rows = training_summary({"data": "SDD", "split": {"train": "train.txt", "val": "val.txt"}, "epochs": 3,
                             "iterations": 480, "minutes": 72.0, "history": history,
                             "config": {"arch": "lite0", "lr": 0.0003, "dice_weight": 0.5},
                             "parity_torch_vs_onnxruntime": {"max_abs_logit_diff": 6.2e-05, "images": 3},
                             "mosaic_prob": 0.35, "notes": [1, 2, 3]})
    by = {r["label"]: r["value"] for r in rows}
    assert by["Data"] == "SDD" and by["Schedule"] == {"epochs": 3, "iterations": 480, "minutes": 72.0}
    assert by["Last of 3 evaluations"] == history[-1] and by["Configuration"] == {"arch": "lite0", "lr": 0.0003}
    assert by["Mosaic prob"] == 0.35 and "Notes" not in by and len(rows) == 7
    assert training_summary(None) == [] and training_summary("SDD v1") == [{"label": "Training", "value": "SDD v1"}]


def test_report_css_keeps_tables_inside_the_page():
    """The template's rules that keep wide content inside an A4 page and the viewport (WeasyPrint and browsers)."""
    css = (TEMPLATES / "report.html").read_text()
    assert "@page { size: A4" in css and "counter(pages)" in css
    assert "overflow-wrap: anywhere" in css and "word-break: break-all" in css
    assert "table.fixed { width: 100%; table-layout: fixed; }" in css
    assert "@media print { body { max-width: none; padding: 0; } #footer { display: none; } }" in css
