"""Smoke test of bench/corrections.py: a pool of 4 val images, 2 other val images to test on, N = 0 (the
control) and 1, one short epoch per fine-tune. It writes its JSON, the control runs once on the base set alone,
the uncertainty and review strategies correct the pool's highest-scored image, the random one is seeded and
reproducible, and every figure is finite."""

from __future__ import annotations

import json
import math

from bench import corrections

from .conftest import SDD, need_shared


def test_choose_is_stable_and_seeded():
    stems, scores = ["a", "b", "c", "d", "e"], [0.1, 0.3, 0.2, 0.3, 0.05]
    assert corrections.choose("uncertainty", stems, scores, 3) == ["b", "d", "c"]  # ties keep pool order
    assert corrections.choose("review", stems, scores, 3) == ["b", "d", "c"]
    draws = [corrections.choose("random", stems, scores, 3, seed) for seed in (0, 0, 1)]
    assert draws[0] == draws[1] and len(set(draws[0])) == 3
    assert any(corrections.choose("random", stems, scores, 3, s) != draws[0] for s in range(1, 20))  # seed matters


def test_corrections_bench_smoke(tmp_path):
    sdd = need_shared(SDD)
    out, png = tmp_path / "corr.json", tmp_path / "corr.png"
    assert corrections.main(["--data", str(sdd), "--limit-val", "2", "--pool", "4", "--n", "0", "1", "--base", "1",
                       "--select", "1", "--epochs", "1", "--batch", "2", "--threads", "2", "--random-seeds", "3",
                       "--json", str(out), "--plot", str(png)]) == 0
    result = json.loads(out.read_text())
    pool, scores, review = result["pool_stems"], result["pool_scores"], result["pool_review_scores"]
    val = (sdd / "val.txt").read_text().split()
    assert result["pool_from"] == "val" and pool == val[:4] and result["val_stems"] == val[4:6]
    assert len(scores) == len(review) == 4 and all(0 <= r < 1 for r in review)
    assert not set(pool) & set(result["base_stems"] + result["select_stems"])
    assert result["settings"]["val_images"] == 2 and result["seeds"]["random"] == [3]
    assert result["cpu"]["model"] and result["start"]["images"] == 2
    (control,) = [r for r in result["rows"] if r["n"] == 0]
    assert control["strategy"] == "none" and control["chosen"] == [] and control["chosen_mean_review"] is None
    assert control["iterations"] == 2 and control["train_images"] == 1  # 4 crops of the one base image, batch 2
    assert all(isinstance(v, float) for v in control["gain"].values() if v is not None)
    rows = {r["strategy"]: r for r in result["rows"] if r["n"]}
    assert set(rows) == {"uncertainty", "review", "random"}
    assert rows["uncertainty"]["chosen"] == [pool[max(range(4), key=lambda i: scores[i])]]
    assert rows["review"]["chosen"] == [pool[max(range(4), key=lambda i: review[i])]]
    assert rows["random"]["seed"] == 3
    assert rows["random"]["chosen"] == corrections.choose("random", pool, scores, 1, 3)
    for r in rows.values():
        assert r["n"] == 1 and r["iterations"] == 4 and r["val"]["images"] == 2
        figures = [*r["val"].values(), *r["gain"].values(), r["cpu_minutes"], r["wall_minutes"],
                   r["chosen_mean_uncertainty"], r["chosen_mean_review"]]
        assert all(isinstance(x, (int, float)) and math.isfinite(x) for x in figures if x is not None)
        assert r["val"]["class_miou"] is not None and r["gain"]["class_miou"] is not None
        assert r["cpu_minutes"] > 0
    assert all(math.isfinite(v) for v in result["start"].values() if v is not None)
    assert png.stat().st_size > 1000


def test_a_flight_flown_higher_is_the_same_ground_shrunk(tmp_path):
    import cv2
    import numpy as np

    sdd = need_shared(SDD)
    stems = (sdd / "val.txt").read_text().split()[:2]
    out = corrections.flown_higher(sdd, stems, 2.0, tmp_path / "flight")
    for s in stems:
        img = cv2.imread(str(out / "images" / f"{s}.jpg"))
        lab = cv2.imread(str(out / "labels" / f"{s}.png"), cv2.IMREAD_UNCHANGED)
        full = cv2.imread(str(sdd / "labels" / f"{s}.png"), cv2.IMREAD_UNCHANGED)
        assert img.shape == (500, 750, 3) and lab.shape == (500, 750)
        assert set(np.unique(lab)) <= set(np.unique(full))  # nearest neighbour: no invented class ids
        assert (lab == full[::2, ::2]).mean() > 0.95
