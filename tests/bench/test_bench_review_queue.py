"""bench/review_queue.py: the error-recall arithmetic on synthetic rows (a score that follows the errors matches
the oracle and beats every random draw; one that runs against them falls below random), Spearman against a
hand-computed case, and a smoke run on three val images with the shipped model."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from bench import review_queue
from tests.conftest import SDD, need_shared


def _rows(errors: list[int], review: list[float], uncertainty: list[float]) -> list[dict]:
    return [{"stem": f"{i:03d}", "review": r, "uncertainty": u, "labelled": 1000,
             "errors": {"class": e, "under": e // 2, "unsafe": e // 10},
             "regions": {"count": 1, "area": 100, "errors": {"class": e // 2, "under": e // 4}}}
            for i, (e, r, u) in enumerate(zip(errors, review, uncertainty))]


def test_recall_at_and_spearman():
    errors = np.array([10.0, 0.0, 30.0, 60.0])
    assert review_queue.recall_at(np.array([3, 2, 0, 1]), errors, 1) == pytest.approx(0.6)
    assert review_queue.recall_at(np.array([3, 2, 0, 1]), errors, 2) == pytest.approx(0.9)
    assert review_queue.recall_at(np.array([0]), np.zeros(3), 1) == 0.0
    assert review_queue.spearman(np.array([1, 2, 3, 4]), np.array([10, 20, 30, 40])) == pytest.approx(1.0)
    assert review_queue.spearman(np.array([1, 2, 3, 4]), np.array([4, 3, 2, 1])) == pytest.approx(-1.0)
    # ranks (0, 1.5, 1.5, 3) against (0, 1, 2, 3): r = 0.9486...
    assert review_queue.spearman(np.array([1, 2, 2, 3]), np.array([1, 2, 3, 4])) == pytest.approx(0.9486833, abs=1e-6)
    assert review_queue.spearman(np.array([1, 1, 1]), np.array([1, 2, 3])) is None


def test_a_score_that_follows_the_errors_beats_random_and_one_against_them_does_not():
    errors = [5, 80, 10, 60, 0, 20, 40, 1, 3, 90]
    follows = [e / 100 for e in errors]
    against = [1 - e / 100 for e in errors]
    a = review_queue.analyse(_rows(errors, follows, against), [2, 5], draws=4000)
    assert a["images"] == 10 and a["totals"]["class"] == sum(errors)
    at2 = a["recall"]["2"]["class"]
    assert at2["review"]["recall"] == pytest.approx(at2["oracle"]) == pytest.approx(170 / 309)
    assert at2["review"]["p"] < 0.05 and at2["random"]["expected"] == pytest.approx(0.2)
    assert abs(at2["random"]["mean"] - 0.2) < 0.02 and at2["random"]["p5"] <= 0.2 <= at2["random"]["p95"]
    assert at2["uncertainty"]["recall"] == pytest.approx(1 / 309) and at2["uncertainty"]["p"] > 0.9
    assert a["spearman"]["review"]["class"] == pytest.approx(1.0)
    assert a["spearman"]["uncertainty"]["class"] == pytest.approx(-1.0)
    reg = a["regions"]["class"]
    assert reg["area_share"] == pytest.approx(0.1) and reg["lift"] == pytest.approx(reg["error_share"] / 0.1)


def test_review_queue_bench_smoke(tmp_path):
    sdd = need_shared(SDD)
    out, png = tmp_path / "rq.json", tmp_path / "rq.png"
    assert review_queue.main(["--data", str(sdd), "--limit", "3", "--n", "1", "2", "--draws", "200", "--threads", "2",
                       "--json", str(out), "--plot", str(png)]) == 0
    result = json.loads(out.read_text())
    assert png.stat().st_size > 0 and result["cpu"]["model"] and result["model"]["sha256"]
    val = (sdd / "val.txt").read_text().split()[:3]
    assert [r["stem"] for r in result["rows"]] == val
    for r in result["rows"]:
        assert 0 <= r["review"] < 1 and 0 <= r["uncertainty"] < 1
        assert 0 < r["labelled"] <= 1500 * 1000
        assert 0 <= r["errors"]["unsafe"] <= r["errors"]["under"] <= r["labelled"]
        assert r["regions"]["errors"]["class"] <= min(r["errors"]["class"], r["regions"]["area"])
    a = result["analysis"]
    assert set(a["recall"]) == {"1", "2"} and set(result["curves"]) == {"1", "2", "3"}
    for per in a["recall"].values():
        for e in per.values():
            assert 0 <= e["review"]["recall"] <= e["oracle"] + 1e-9 <= 1 + 1e-9
            assert all(math.isfinite(x) for x in (e["random"]["mean"], e["review"]["p"], e["uncertainty"]["p"]))
