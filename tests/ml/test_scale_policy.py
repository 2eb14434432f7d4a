"""The GSD -> working-scale rule (app/ml/scale_policy.py) and the segmenter running its plans."""

from __future__ import annotations

import json

import numpy as np
import pytest

from app.cli import main
from app.ml.scale_policy import Budget, GsdRange, fixed_plan, plan_scale, tile_count
from app.ml.segmenter import Segmenter

RANGE = GsdRange(reference_cm=3.5, validated_cm=(0.9, 7.2))


def test_unknown_gsd_keeps_the_fit_into_the_working_box():
    plan = plan_scale(1500, 1000, 768, 512, None, None, RANGE)
    assert plan.status == "unknown" and plan.policy == "downscale" and plan.tiles == 1
    assert plan.working_scale == pytest.approx(768 / 1500) and plan.working_gsd_cm is None
    assert "no ground scale" in plan.note
    no_range = plan_scale(1500, 1000, 768, 512, 0.02, "exif", None)
    assert no_range.status == "unknown" and "no GSD range" in no_range.note


def test_known_gsd_brings_objects_to_the_reference_scale():
    # an SDD-like image at 1.75 cm/px is halved: one 750x500 pass, at the reference GSD
    sdd = plan_scale(1500, 1000, 768, 512, 0.0175, "flight", RANGE)
    assert sdd.status == "known" and sdd.working_scale == pytest.approx(0.5) and sdd.tiles == 1
    assert sdd.working_gsd_cm == pytest.approx(3.5) and sdd.in_validated_range and not sdd.capped
    # the same ground from 3x higher on a 1500x1000 image: upscaled 1.5x and tiled
    high = plan_scale(1500, 1000, 768, 512, 0.0525, "flight", RANGE)
    assert high.working_scale == pytest.approx(1.5) and high.tiles == tile_count(1500, 1000, 1.5, 768, 512, 0.25) > 1
    assert high.working_gsd_cm == pytest.approx(3.5) and high.in_validated_range


def test_out_of_range_and_capped_plans_say_why():
    far = plan_scale(1000, 700, 768, 512, 0.30, "manual", RANGE)  # 30 cm/px: satellite-like
    assert far.working_scale == pytest.approx(Budget().max_upscale) and "upscaling limited" in far.capped
    assert far.in_validated_range is False and "outside the validated" in far.note
    assert far.working_gsd_cm == pytest.approx(30 / Budget().max_upscale)


def test_huge_images_stay_within_the_tile_budget():
    # a 12000x8000 image at 3.5 cm/px would need ~300 tiles at native scale; the budget caps it
    plan = plan_scale(12000, 8000, 768, 512, 0.035, "exif", RANGE, budget=Budget(max_tiles=40))
    assert plan.tiles <= 40 and plan.capped.startswith("tile budget")
    assert plan.working_scale < 1 and plan.working_gsd_cm > 3.5
    assert tile_count(12000, 8000, plan.working_scale * 1.05, 768, 512, 0.25) > 40  # the largest that fits


def test_bad_gsd_is_refused():
    with pytest.raises(ValueError, match="positive number of metres per pixel"):
        plan_scale(100, 100, 768, 512, -1.0, "manual", RANGE)


def test_fixed_policies_ignore_the_gsd():
    assert fixed_plan(1500, 1000, 768, 512, "downscale", 1.0).working_scale == pytest.approx(768 / 1500)
    tile = fixed_plan(1500, 1000, 768, 512, "tile", 1.0)
    assert tile.status == "fixed" and tile.tiles == tile_count(1500, 1000, 1.0, 768, 512, 0.25)


def test_segmenter_runs_the_plan_it_reports(tiny_model, rgb_image):
    seg = Segmenter.from_path(tiny_model, threads=1)  # tiny card: reference 2 cm/px
    h, w = rgb_image.shape[:2]
    calls = []
    run = seg.backend.run
    seg.backend.run = lambda x: calls.append(x.shape) or run(x)
    plan = seg.plan(w, h, 0.03, "manual")  # 1.5x the reference: upscaled and tiled
    out = seg.predict(rgb_image, plan)
    assert out.plan is plan and out.class_ids.shape == (h, w)
    assert len(calls) == plan.tiles > 1 and plan.working_scale == pytest.approx(1.5)
    calls.clear()
    assert seg.predict(rgb_image).plan.status == "unknown" and len(calls) == 1


def test_predict_cli_records_the_scale_used(tmp_path, tiny_model, rgb_image):
    import cv2

    img = tmp_path / "a.png"
    cv2.imwrite(str(img), rgb_image[:, :, ::-1])
    assert main(["predict", str(img), "--out", str(tmp_path / "o"), "--model", str(tiny_model),
                 "--gsd-cm", "4"]) == 0
    scale = json.loads((tmp_path / "o" / "a.json").read_text())["scale"]
    assert scale["status"] == "known" and scale["gsd_cm"] == 4 and scale["working_scale"] == 2
    assert scale["tiles"] > 1 and scale["gsd_source"] == "flight"
    assert main(["predict", str(img), "--out", str(tmp_path / "u"), "--model", str(tiny_model)]) == 0
    assert json.loads((tmp_path / "u" / "a.json").read_text())["scale"]["status"] == "unknown"
    assert np.asarray(cv2.imread(str(tmp_path / "o" / "a.risk.png"), cv2.IMREAD_UNCHANGED)).shape == rgb_image.shape[:2]
