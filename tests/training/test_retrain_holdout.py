"""Which accepted labels a retrain keeps out of training, and what its held-out comparison says."""

from __future__ import annotations

import pytest

from app.services.retraining import MIN_LABELS_TO_HOLD_OUT, held_out_indices, verdict


@pytest.mark.parametrize("n", range(MIN_LABELS_TO_HOLD_OUT, 40))
def test_a_fifth_is_held_out_spread_over_the_labels_and_some_always_train(n):
    held = held_out_indices(n, 0.2)
    assert len(held) == len(set(held)) == max(1, round(n * 0.2)) and all(0 <= i < n for i in held)
    if len(held) > 1:  # spread: no two held-out labels closer than half the even spacing
        assert min(b - a for a, b in zip(held, held[1:])) >= n / len(held) / 2
    assert len(held_out_indices(n, 0.99)) == n - 1  # never all of them


def test_too_few_labels_or_no_share_hold_nothing_out():
    assert held_out_indices(MIN_LABELS_TO_HOLD_OUT - 1, 0.5) == [] and held_out_indices(50, 0.0) == []


def _cmp(before: tuple, after: tuple) -> dict:
    keys = ("class_miou", "risk_miou", "high_risk_called_safe")
    return {"before": dict(zip(keys, before)), "after": dict(zip(keys, after)), "images": 2}


def test_the_verdict_reads_the_held_out_comparison_only():
    better = {"held_out": _cmp((0.5, 0.7, 0.04), (0.52, 0.71, 0.03)),
              "corrected": _cmp((0.5, 0.7, 0.04), (0.3, 0.5, 0.2))}  # trained-on figures do not count
    assert verdict(better)["status"] == "better"
    safety = verdict({"held_out": _cmp((0.5, 0.7, 0.04), (0.55, 0.75, 0.05))})
    assert safety["status"] == "worse" and "level 4/5 called safe 4.00% -> 5.00%" in safety["reason"]
    risk = verdict({"held_out": _cmp((0.5, 0.7, None), (0.55, 0.69, None))})
    assert risk["status"] == "worse" and "risk mIoU" in risk["reason"] and "class" not in risk["reason"]
    assert verdict({"held_out": None, "corrected": _cmp((0.5, 0.7, 0.0), (0.9, 0.9, 0.0))})["status"] == "unmeasured"
