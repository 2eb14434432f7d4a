"""Segmentation metrics: confusion matrix, folding through a risk table, summaries, the safety figure."""

from __future__ import annotations

import numpy as np
import pytest

from app.risk.metrics import confusion_matrix, fold_confusion, summarize, under_predicted_share
from app.risk.tables import default_table
from app.risk.taxonomy import NUM_CLASSES, NUM_LEVELS

# truth / prediction pairs that give the 3x3 confusion (rows truth, columns prediction)
#   [[3, 1, 0],
#    [1, 2, 1],
#    [0, 0, 2]]
TRUTH = np.array([[0, 0, 0, 0, 1], [1, 1, 1, 2, 2]], dtype=np.uint8)
PRED = np.array([[0, 0, 0, 1, 0], [1, 1, 2, 2, 2]], dtype=np.uint8)
CM = np.array([[3, 1, 0], [1, 2, 1], [0, 0, 2]])


def test_confusion_by_hand():
    cm = confusion_matrix(TRUTH, PRED, 3)
    assert cm.dtype == np.int64
    np.testing.assert_array_equal(cm, CM)


def test_summary_3x3_by_hand():
    s = summarize(CM)
    # tp = [3, 2, 2], truth counts = [4, 4, 2], predicted counts = [4, 3, 3], total 10
    assert s["pixels"] == 10
    assert s["acc"] == pytest.approx(7 / 10)
    # IoU = tp / (truth + pred - tp) = [3/5, 2/5, 2/3]; mean = (9 + 6 + 10) / 15 / 3 = 5/9
    assert s["per_class_iou"] == pytest.approx([3 / 5, 2 / 5, 2 / 3])
    assert s["miou"] == pytest.approx(5 / 9)
    # F1 = 2 tp / (truth + pred) = [6/8, 4/7, 4/5]; mean = (105 + 80 + 112) / 140 / 3 = 99/140
    assert s["per_class_f1"] == pytest.approx([3 / 4, 4 / 7, 4 / 5])
    assert s["f1"] == pytest.approx(99 / 140)
    # recall = tp / truth = [3/4, 1/2, 1]; balanced accuracy = 2.25 / 3 = 0.75
    assert s["per_class_recall"] == pytest.approx([3 / 4, 1 / 2, 1.0])
    assert s["bal_acc"] == pytest.approx(0.75)


def test_class_absent_from_truth_and_prediction_is_left_out():
    # the 3x3 case padded with a class 3 that nobody saw: its IoU/F1/recall are None and means are unchanged
    cm = np.zeros((4, 4), dtype=np.int64)
    cm[:3, :3] = CM
    s = summarize(cm)
    assert s["per_class_iou"][3] is None
    assert s["per_class_f1"][3] is None
    assert s["per_class_recall"][3] is None
    assert s["miou"] == pytest.approx(5 / 9)
    assert s["f1"] == pytest.approx(99 / 140)
    assert s["bal_acc"] == pytest.approx(0.75)
    assert s["acc"] == pytest.approx(0.7)


def test_class_only_predicted_counts_zero_iou_but_no_recall():
    # truth [0, 0, 0, 1], prediction [0, 0, 2, 1]: class 2 is predicted once but never true
    #   cm = [[2, 0, 1], [0, 1, 0], [0, 0, 0]]
    # IoU: class 0 = 2/3, class 1 = 1/1, class 2 = 0/1 = 0 -> mIoU = (2/3 + 1 + 0) / 3 = 5/9
    # recall: class 0 = 2/3, class 1 = 1, class 2 undefined (no true pixel) -> bal_acc = (2/3 + 1) / 2 = 5/6
    # F1: class 0 = 4/5, class 1 = 1, class 2 = 0 -> mean 3/5
    cm = confusion_matrix(np.array([0, 0, 0, 1]), np.array([0, 0, 2, 1]), 3)
    np.testing.assert_array_equal(cm, [[2, 0, 1], [0, 1, 0], [0, 0, 0]])
    s = summarize(cm)
    assert s["per_class_iou"] == pytest.approx([2 / 3, 1.0, 0.0])
    assert s["miou"] == pytest.approx(5 / 9)
    assert s["per_class_recall"][:2] == pytest.approx([2 / 3, 1.0])
    assert s["per_class_recall"][2] is None
    assert s["bal_acc"] == pytest.approx(5 / 6)
    assert s["per_class_f1"] == pytest.approx([4 / 5, 1.0, 0.0])
    assert s["f1"] == pytest.approx(3 / 5)
    assert s["acc"] == pytest.approx(3 / 4)


def test_per_class_values_are_python_floats():
    s = summarize(CM)
    assert all(type(v) is float for v in s["per_class_iou"])
    assert type(s["miou"]) is float and type(s["acc"]) is float and type(s["pixels"]) is int


def test_empty_confusion():
    s = summarize(np.zeros((3, 3), dtype=np.int64))
    assert s["acc"] is None and s["miou"] is None and s["f1"] is None and s["bal_acc"] is None
    assert s["per_class_iou"] == [None, None, None]
    assert s["pixels"] == 0


def test_perfect_prediction():
    t = np.array([[0, 1], [2, 2]])
    s = summarize(confusion_matrix(t, t, 3))
    assert s["acc"] == 1.0 and s["miou"] == 1.0 and s["f1"] == 1.0 and s["bal_acc"] == 1.0


def test_ignore_pixels_never_counted():
    # adding 255-truth pixels, whatever is predicted there, leaves the confusion unchanged
    truth = np.concatenate([TRUTH.ravel(), [255, 255, 255]]).astype(np.uint8)
    pred = np.concatenate([PRED.ravel(), [0, 2, 1]]).astype(np.uint8)
    cm = confusion_matrix(truth, pred, 3)
    np.testing.assert_array_equal(cm, CM)
    assert cm.sum() == 10


def test_all_ignored_gives_zero_matrix():
    cm = confusion_matrix(np.full((4, 4), 255, dtype=np.uint8), np.zeros((4, 4), dtype=np.uint8), 5)
    np.testing.assert_array_equal(cm, np.zeros((5, 5)))


def test_shape_mismatch_raises():
    with pytest.raises(ValueError, match="differ in shape"):
        confusion_matrix(np.zeros((2, 3), np.uint8), np.zeros((3, 2), np.uint8), 3)


@pytest.mark.parametrize(
    "truth, pred",
    [
        ([0, 3], [0, 0]),  # truth id 3 with 3 classes
        ([0, 1], [0, 3]),  # predicted id 3
        ([0, 1], [0, 255]),  # a prediction is never the ignore id
        ([0, 1], [0, -1]),  # negative prediction
    ],
)
def test_out_of_range_ids_raise(truth, pred):
    with pytest.raises(ValueError, match=r"ids must lie in 0..2"):
        confusion_matrix(np.array(truth), np.array(pred), 3)


def test_confusion_matches_naive_count():
    rng = np.random.default_rng(0)
    t = rng.integers(0, NUM_CLASSES, (37, 41)).astype(np.uint8)
    p = rng.integers(0, NUM_CLASSES, (37, 41)).astype(np.uint8)
    t[rng.random(t.shape) < 0.1] = 255
    ref = np.zeros((NUM_CLASSES, NUM_CLASSES), dtype=np.int64)
    for a, b in zip(t.ravel(), p.ravel()):
        if a != 255:
            ref[a, b] += 1
    np.testing.assert_array_equal(confusion_matrix(t, p, NUM_CLASSES), ref)


# --------------------------------------------------------------------------------------------- folding


def test_fold_by_hand():
    # classes 0,1 -> level 0; class 2 -> level 1
    #   level cm = [[3+1+1+2, 0+1], [0+0, 2]] = [[7, 1], [0, 2]]
    folded = fold_confusion(CM, [0, 0, 1], 2)
    np.testing.assert_array_equal(folded, [[7, 1], [0, 2]])
    assert folded.sum() == CM.sum()


def test_fold_leaves_empty_levels_zero():
    folded = fold_confusion(CM, [0, 2, 2], 4)  # levels 1 and 3 have no class
    # level 0 <- class 0, level 2 <- classes 1, 2
    np.testing.assert_array_equal(folded, [[3, 0, 1, 0], [0, 0, 0, 0], [1, 0, 5, 0], [0, 0, 0, 0]])


def test_fold_equals_confusion_of_mapped_arrays():
    rng = np.random.default_rng(1)
    t = rng.integers(0, NUM_CLASSES, (50, 60)).astype(np.uint8)
    p = rng.integers(0, NUM_CLASSES, (50, 60)).astype(np.uint8)
    t[rng.random(t.shape) < 0.15] = 255
    table = default_table()
    lut = table.lut()  # 255 -> 255 keeps the ignore pixels ignored after mapping
    direct = confusion_matrix(lut[t], lut[p], NUM_LEVELS)
    folded = fold_confusion(confusion_matrix(t, p, NUM_CLASSES), table.levels, NUM_LEVELS)
    np.testing.assert_array_equal(folded, direct)


# --------------------------------------------------------------------------------------------- safety figure


def test_under_predicted_share_by_hand():
    lc = np.zeros((6, 6), dtype=np.int64)
    # true level 5 (person): 6 pixels called 5, 1 called 0, 1 called 1, 2 called 2
    lc[5, [5, 0, 1, 2]] = [6, 1, 1, 2]
    # true level 4 (car): 8 pixels called 4, 2 called 0
    lc[4, [4, 0]] = [8, 2]
    # other rows must not matter
    lc[0, 0], lc[1, 0], lc[3, 0] = 100, 50, 9
    # (1 + 1 + 2) / (10 + 10) = 0.2 with at_most=1
    assert under_predicted_share(lc) == pytest.approx(4 / 20)
    # at_most=0: only predictions at level 0 -> (1 + 2) / 20
    assert under_predicted_share(lc, at_most=0) == pytest.approx(3 / 20)
    # at_most=2 also counts the 2 pixels called 2 -> 6 / 20
    assert under_predicted_share(lc, at_most=2) == pytest.approx(6 / 20)
    # people only: (1 + 1) / 10
    assert under_predicted_share(lc, high=(5,)) == pytest.approx(2 / 10)


def test_under_predicted_share_none_without_high_pixels():
    lc = np.zeros((6, 6), dtype=np.int64)
    lc[0, 0] = 5
    lc[1, 4] = 3  # a low pixel predicted high is not a true high pixel
    assert under_predicted_share(lc) is None


def test_under_predicted_share_zero_when_safe():
    lc = np.zeros((6, 6), dtype=np.int64)
    lc[5, 5], lc[4, 3] = 4, 2  # a car called level 3 is not "safe ground" (<= 1)
    assert under_predicted_share(lc) == 0.0
