"""Smoke test of bench/corrections.py: a pool of 4 val images, 2 other val images to test on, N = 0 (the
control) and 1, one short epoch per fine-tune. It writes its JSON, the control runs once on the base set alone,
the uncertainty and review strategies correct the pool's highest-scored image, the random one is seeded and
reproducible, and every figure is finite."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from bench import corrections
from tests.conftest import SDD, need_shared


def test_choose_is_stable_and_seeded():
    stems, scores = ["a", "b", "c", "d", "e"], [0.1, 0.3, 0.2, 0.3, 0.05]
    assert corrections.choose("uncertainty", stems, scores, 3) == ["b", "d", "c"]  # ties keep pool order
    assert corrections.choose("review", stems, scores, 3) == ["b", "d", "c"]
    draws = [corrections.choose("random", stems, scores, 3, seed) for seed in (0, 0, 1)]
    assert draws[0] == draws[1] and len(set(draws[0])) == 3
    assert any(corrections.choose("random", stems, scores, 3, s) != draws[0] for s in range(1, 20))  # seed matters


def test_balanced_is_a_batch_by_safety_and_class_coverage_in_turn():
    doubts = np.zeros((5, 2))
    doubts[:, 0] = [.30, .28, 0, .01, .2]
    doubts[2, 1] = .05  # the one image of a second class
    stems, safety = ["a", "b", "c", "d", "e"], [0.1, 0.4, 0.0, 0.3, 0.2]
    assert corrections.choose("safety", stems, safety, 3) == ["b", "d", "e"]  # a ranking, for contrast
    assert corrections.choose("balanced", stems, safety, 3, doubts=doubts.tolist()) == ["b", "c", "d"]


@pytest.mark.torch
def test_corrections_bench_smoke(tmp_path):
    sdd = need_shared(SDD)
    out, png = tmp_path / "corr.json", tmp_path / "corr.png"
    assert corrections.main(["--data", str(sdd), "--limit-val", "2", "--pool", "4", "--n", "0", "1", "--base", "1",
                       "--select", "1", "--epochs", "1", "--batch", "2", "--threads", "2", "--random-seeds", "3",
                       "--strategies", "uncertainty", "review", "safety", "balanced", "random",
                       "--json", str(out), "--plot", str(png)]) == 0
    result = json.loads(out.read_text())
    (fold,) = result["folds"]
    pool, scores, review = fold["pool_stems"], fold["pool_scores"], fold["pool_review_scores"]
    val = (sdd / "val.txt").read_text().split()
    assert result["pool_from"] == "val" and pool == val[:4] and fold["val_stems"] == val[4:6]
    assert len(scores) == len(review) == 4 and all(0 <= r < 1 for r in review)
    assert not set(pool) & set(result["base_stems"] + result["select_stems"])
    assert result["settings"]["val_images"] == 2 and result["seeds"] == {"random": [3], "train": [0]}
    assert result["cpu"]["model"] and fold["start"]["images"] == 2
    (control,) = [r for r in result["rows"] if r["n"] == 0]
    assert control["strategy"] == "none" and control["chosen"] == [] and control["chosen_mean_review"] is None
    assert control["iterations"] == 2 and control["train_images"] == 1  # 4 crops of the one base image, batch 2
    assert all(isinstance(v, float) for v in control["gain"].values() if v is not None)
    rows = {r["strategy"]: r for r in result["rows"] if r["n"]}
    assert set(rows) == {"uncertainty", "review", "safety", "balanced", "random"}
    doubts = np.array(fold["pool_class_doubts"])
    assert doubts.shape == (4, 24) and np.allclose(doubts.sum(axis=1), scores, atol=1e-4)
    safety = fold["pool_safety_scores"]
    assert rows["balanced"]["chosen"] == rows["safety"]["chosen"]  # N = 1: its one safety pick
    assert rows["safety"]["chosen"] == [pool[max(range(4), key=lambda i: safety[i])]]
    assert rows["uncertainty"]["chosen"] == [pool[max(range(4), key=lambda i: scores[i])]]
    assert rows["review"]["chosen"] == [pool[max(range(4), key=lambda i: review[i])]]
    assert rows["random"]["seed"] == 3
    assert rows["random"]["chosen"] == corrections.choose("random", pool, scores, 1, 3)
    for r in rows.values():
        assert r["n"] == 1 and r["iterations"] == 4 and r["val"]["images"] == 2
        figures = [*(r["val"][k] for k in corrections.METRICS), *r["gain"].values(), r["cpu_minutes"],
                   r["wall_minutes"],
                   r["chosen_mean_uncertainty"], r["chosen_mean_review"], r["chosen_mean_safety"]]
        assert all(isinstance(x, (int, float)) and math.isfinite(x) for x in figures if x is not None)
        assert r["val"]["class_miou"] is not None and r["gain"]["class_miou"] is not None
        assert r["cpu_minutes"] > 0
        detail = r["val"]["detail"]  # the closer look: per class, per level, level 5 alone
        assert len(detail["class_iou"]) == 24 and len(detail["level_iou"]) == 6
        assert np.array(detail["level_confusion"]).shape == (6, 6) and np.sum(detail["level_confusion"]) > 0
        assert detail["people_called_safe"] is None or 0 <= detail["people_called_safe"] <= 1
    assert all(math.isfinite(fold["start"][k]) for k in corrections.METRICS if fold["start"][k] is not None)
    summary = result["summary"]["1"]  # one cell: gains over its control, each ranking paired with random
    assert summary["review"]["over"] == "control" and summary["review"]["cells"] == 1
    assert summary["review"]["class_miou"]["values"] == [
        pytest.approx(rows["review"]["gain"]["class_miou"] - control["gain"]["class_miou"])]
    assert summary["review"]["minus_random"]["class_miou"]["values"] == [
        pytest.approx(rows["review"]["gain"]["class_miou"] - rows["random"]["gain"]["class_miou"])]
    assert png.stat().st_size > 1000


@pytest.mark.torch
def test_blended_models_run_from_the_tuned_one_to_the_start(tmp_path, capsys):
    """--blend 0 1 tests each fine-tuned model blended with its start: keep 0 is the fine-tuned model itself,
    keep 1 the start (its gain 0 on every figure), each summarised like the fine-tuned models. The fine-tunes
    replay (--base-per-epoch 1): an epoch of one of the two base images' worth of crops, plus the correction."""
    sdd = need_shared(SDD)
    out = tmp_path / "blend.json"
    assert corrections.main(["--data", str(sdd), "--limit-val", "2", "--pool", "4", "--n", "0", "1", "--base", "2",
                             "--base-per-epoch", "1",
                             "--select", "1", "--epochs", "1", "--batch", "2", "--threads", "2",
                             "--strategies", "uncertainty", "--blend", "0", "1", "--json", str(out),
                             "--plot", str(tmp_path / "blend.png")]) == 0
    result = json.loads(out.read_text())
    control, ranked = result["rows"]
    assert result["settings"]["base_per_epoch"] == 1 and control["train_images"] == 2
    assert (control["iterations"], ranked["iterations"]) == (2, 4)  # 4 crops of 1 and of 1 + 1 images, batch 2
    assert result["blend"] == [0.0, 1.0] and set(control["blended"]) == set(ranked["blended"]) == {"0", "1"}
    for row in (control, ranked):
        for k in corrections.METRICS:
            if row["val"][k] is not None:
                assert row["blended"]["0"]["val"][k] == pytest.approx(row["val"][k], abs=1e-6)
                assert row["blended"]["1"]["gain"][k] == pytest.approx(0.0, abs=1e-6)
    tuned, start = (result["blended_summary"][k]["1"]["uncertainty"]["class_miou"]["values"] for k in ("0", "1"))
    assert tuned == [pytest.approx(result["summary"]["1"]["uncertainty"]["class_miou"]["values"][0])]
    assert start == [pytest.approx(0.0, abs=1e-6)]
    assert "blended with the start, keep 1" in capsys.readouterr().out
    assert (tmp_path / "blend.png").stat().st_size > 1000  # with the row of blends


def _row(fold, train_seed, strategy, seed, n, class_miou, safe):
    gain = {"class_miou": class_miou, "risk_miou": 0.0, "person_iou": None, "high_risk_called_safe": safe}
    return {"fold": fold, "train_seed": train_seed, "strategy": strategy, "seed": seed, "n": n, "gain": gain}


def test_summary_pairs_each_ranking_with_random_in_its_own_cell():
    rows = [_row(0, 0, "none", None, 0, -0.02, 0.01), _row(0, 0, "review", None, 5, 0.01, 0.00),
            _row(0, 0, "random", 0, 5, -0.03, 0.02), _row(0, 0, "random", 1, 5, -0.01, 0.00),
            _row(1, 0, "none", None, 0, 0.00, 0.00), _row(1, 0, "review", None, 5, -0.01, 0.02),
            _row(1, 0, "random", 0, 5, 0.01, 0.00),
            _row(1, 1, "review", None, 5, 0.5, 0.0)]  # a cell without its control: left out
    s = corrections.summarise(rows)["5"]
    assert s["review"]["cells"] == s["random"]["cells"] == 2 and s["review"]["over"] == "control"
    assert s["review"]["class_miou"]["values"] == pytest.approx([0.03, -0.01])
    assert s["random"]["class_miou"]["values"] == pytest.approx([0.0, 0.01])  # draws averaged in the cell
    paired = s["review"]["minus_random"]
    assert paired["class_miou"]["values"] == pytest.approx([0.03, -0.02])
    assert paired["class_miou"]["mean"] == pytest.approx(0.005) and paired["class_miou"]["better"] == 1
    assert paired["high_risk_called_safe"]["values"] == pytest.approx([-0.01, 0.02])
    assert paired["high_risk_called_safe"]["better"] == 1  # lower is better for the safety figure
    assert paired["person_iou"] == {"mean": None, "sd": None, "values": [], "better": 0}


def test_folds_swap_the_new_flight_and_its_test_set():
    class Args:
        pool_from, pool, folds, limit_val = "val", 3, 2, None

    val, train = [f"v{i}" for i in range(7)], [f"t{i}" for i in range(10)]
    assert corrections.fold_sets(Args, train, val) == [(val[:3], val[3:]), (val[3:6], val[:3] + val[6:])]
    Args.folds = 3
    with pytest.raises(SystemExit, match="3 folds of 3 need 9"):
        corrections.fold_sets(Args, train, val)
    Args.pool_from, Args.folds = "train", 1
    assert corrections.fold_sets(Args, train, val) == [(train[-3:], val)]


def test_a_flight_flown_higher_is_the_same_ground_shrunk(tmp_path):
    import cv2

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


def test_combine_summarises_the_cells_of_runs_under_disjoint_training_seeds_or_of_other_strategies(tmp_path, capsys):
    from pathlib import Path

    timing = {"iterations": 4, "cpu_minutes": 0.1, "wall_minutes": 0.1}

    def run_json(name, train_seed, review_gain, **changed):
        result = {"command": f"python bench/corrections.py --train-seeds {train_seed}", "cpu": {"model": "x"},
                  "settings": {"epochs": 3, "pool": 2}, "start_model": {"path": "m.onnx", "sha256": "s"},
                  "ranker_model": {"sha256": "r"}, "pool_from": "val", "altitude_factor": 4.0,
                  "base_stems": ["b"], "select_stems": ["s"],
                  "folds": [{"fold": 0, "pool_stems": ["p", "q"], "start": {"images": 2, **dict.fromkeys(
                      ("class_miou", "risk_miou", "person_iou", "high_risk_called_safe"), 0.5)}}],
                  "seeds": {"random": [0], "train": [train_seed]},
                  "rows": [{**_row(0, train_seed, "none", None, 0, 0.0, 0.0), **timing},
                           {**_row(0, train_seed, "review", None, 1, review_gain, 0.0), **timing},
                           {**_row(0, train_seed, "random", 0, 1, 0.0, 0.0), **timing}], **changed}
        path = tmp_path / name
        path.write_text(json.dumps(result))
        return str(path)

    a, b = run_json("a.json", 0, 0.02), run_json("b.json", 1, -0.01)
    out = tmp_path / "c.json"
    assert corrections.main(["--combine", a, b, "--json", str(out)]) == 0
    c = json.loads(out.read_text())
    assert c["seeds"]["train"] == [0, 1] and len(c["rows"]) == 6 and c["command"].endswith(f"{b} --json {out}")
    assert [r["json"] for r in c["combined_from"]] == [a, b]
    paired = c["summary"]["1"]["review"]["minus_random"]["class_miou"]
    assert paired["values"] == pytest.approx([0.02, -0.01]) and paired["better"] == 1
    assert "review - random" in capsys.readouterr().out
    with pytest.raises(SystemExit, match="the same run twice"):
        corrections.combine([a, run_json("d.json", 0, 0.0)])
    added = json.loads(Path(a).read_text())  # a later run of another strategy in a's cell
    added.update(rows=[{**_row(0, 0, "balanced", None, 1, 0.05, -0.01), **timing}], seeds={"random": [7], "train": [0]},
                 settings={**added["settings"], "n": [1]})
    (tmp_path / "h.json").write_text(json.dumps(added))
    both = corrections.combine([a, str(tmp_path / "h.json")])
    assert both["seeds"] == {"random": [0], "train": [0]} and len(both["rows"]) == 4
    assert both["summary"]["1"]["balanced"]["minus_random"]["class_miou"]["values"] == pytest.approx([0.05])
    assert both["summary"]["1"]["balanced"]["class_miou"]["values"] == pytest.approx([0.05])  # over a's control
    with pytest.raises(SystemExit, match="settings differ"):
        corrections.combine([a, run_json("e.json", 2, 0.0, settings={"epochs": 1, "pool": 2})])
    moved = run_json("f.json", 3, 0.0, start_model={"path": "elsewhere/m.onnx", "sha256": "s"})
    assert len(corrections.combine([a, moved])["rows"]) == 6  # the same start model, from another path
    with pytest.raises(SystemExit, match="start_model differ"):
        corrections.combine([a, run_json("g.json", 4, 0.0, start_model={"path": "m.onnx", "sha256": "t"})])


def test_against_pairs_each_run_with_the_same_run_of_another_recipe(tmp_path, capsys):
    """``--against``: runs are paired by cell, strategy, seed and N, unblended and at each share both blended at;
    a JSON of other cells' flight is refused."""

    def blended(r):
        half = {k: v / 2 if v is not None else None for k, v in r["gain"].items()}
        return {**r, "iterations": 4, "cpu_minutes": 0.1, "wall_minutes": 0.1, "blended": {"0.5": {"gain": half}}}

    start = {"images": 2, **dict.fromkeys(("class_miou", "risk_miou", "person_iou", "high_risk_called_safe"), 0.5)}

    def result(rows, base, **changed):
        return {"command": "python bench/corrections.py", "cpu": {"model": "x"},
                "settings": {"epochs": 3, "base": base}, "start_model": {"path": "m.onnx", "sha256": "s"},
                "ranker_model": {"sha256": "r"}, "pool_from": "train", "altitude_factor": 1.0,
                "base_stems": [str(i) for i in range(base)], "select_stems": ["s"],
                "folds": [{"fold": 0, "pool_stems": ["p", "q"], "start": start}],
                "seeds": {"random": [0], "train": [0]},
                "rows": [blended(r) for r in rows], "blended_summary": {"0.5": {}}, **changed}

    ours = result([_row(0, 0, "none", None, 0, 0.02, 0.01), _row(0, 0, "balanced", None, 2, 0.04, -0.02),
                   _row(0, 0, "random", 0, 2, -0.01, 0.0), _row(0, 1, "random", 0, 2, 0.03, 0.0)], 8)
    theirs = result([_row(0, 0, "none", None, 0, 0.00, 0.00), _row(0, 0, "balanced", None, 2, 0.06, 0.01),
                     _row(0, 0, "random", 0, 2, 0.01, 0.02)], 2)  # no training seed 1: that run is not paired
    other = tmp_path / "other.json"
    other.write_text(json.dumps(theirs))
    a = corrections.against(ours, str(other))
    assert a["pairs"] == 3 and a["differs"] == {"base": [8, 2], "base_stems": ["8 (0..7)", "2 (0..1)"]}
    unblended = a["by_keep"]["0"]
    control, bal = unblended["0"]["none"], unblended["2"]["balanced"]
    assert control["class_miou"]["this"] == pytest.approx(0.02) and control["class_miou"]["not_worse"] == [1, 1]
    assert bal["class_miou"]["minus_other"]["values"] == pytest.approx([-0.02])
    assert bal["class_miou"]["minus_other"]["better"] == 0
    safe = bal["high_risk_called_safe"]
    assert safe["minus_other"]["values"] == pytest.approx([-0.03]) and safe["minus_other"]["better"] == 1
    assert safe["not_worse"] == [1, 0]  # lower is better: -0.02 is not worse than the start, +0.01 is
    assert unblended["2"]["random"]["runs"] == 1 and bal["person_iou"]["this"] is None  # no figure: none compared
    assert a["by_keep"]["0.5"]["2"]["balanced"]["class_miou"]["minus_other"]["values"] == pytest.approx([-0.01])
    (tmp_path / "ours.json").write_text(json.dumps(ours))
    out = tmp_path / "c.json"
    assert corrections.main(["--combine", str(tmp_path / "ours.json"), "--against", str(other),
                             "--json", str(out)]) == 0
    assert json.loads(out.read_text())["against"]["by_keep"] == json.loads(json.dumps(a["by_keep"]))
    assert "keep 0.5 N=2 balanced" in capsys.readouterr().out
    moved = tmp_path / "moved.json"
    moved.write_text(json.dumps({**theirs, "folds": [{"fold": 0, "pool_stems": ["p", "x"], "start": {}}]}))
    with pytest.raises(SystemExit, match="folds differ"):
        corrections.against(ours, str(moved))
