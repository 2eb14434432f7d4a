"""Segmentation metrics from a confusion matrix, for classes and for risk levels.

``confusion[t, p]`` counts pixels of true class ``t`` predicted as ``p`` (ignore-index pixels are never
counted). Rule for means: a class that is absent from both truth and prediction (its row and column are
all zero) has an undefined IoU/F1/recall and is left out of every mean; it is reported as ``None`` per
class. Balanced accuracy is the mean recall over classes present in the truth.
"""

from __future__ import annotations

import numpy as np

from app.risk.taxonomy import IGNORE_INDEX


def confusion_matrix(truth: np.ndarray, pred: np.ndarray, num_classes: int) -> np.ndarray:
    """(num_classes, num_classes) int64 counts; truth pixels equal to 255 are skipped."""
    if truth.shape != pred.shape:
        raise ValueError(f"truth {truth.shape} and prediction {pred.shape} differ in shape")
    t = truth.ravel().astype(np.int64)
    p = pred.ravel().astype(np.int64)
    keep = t != IGNORE_INDEX
    t, p = t[keep], p[keep]
    if t.size and (t.max() >= num_classes or p.max() >= num_classes or p.min() < 0):
        raise ValueError(f"ids must lie in 0..{num_classes - 1}")
    return np.bincount(t * num_classes + p, minlength=num_classes * num_classes).reshape(num_classes, num_classes)


def fold_confusion(confusion: np.ndarray, levels: np.ndarray | list[int], num_levels: int) -> np.ndarray:
    """Fold a class confusion matrix through a class->level table into a level confusion matrix."""
    levels = np.asarray(levels)
    onehot = np.zeros((confusion.shape[0], num_levels), dtype=np.int64)
    onehot[np.arange(confusion.shape[0]), levels] = 1
    return onehot.T @ confusion @ onehot


def _ratio(num: np.ndarray, den: np.ndarray) -> np.ndarray:
    out = np.full(num.shape, np.nan)
    np.divide(num, den, out=out, where=den > 0)
    return out


def _nanmean(x: np.ndarray) -> float | None:
    x = x[~np.isnan(x)]
    return float(x.mean()) if x.size else None


def _listed(x: np.ndarray) -> list[float | None]:
    return [None if np.isnan(v) else float(v) for v in x]


def summarize(confusion: np.ndarray) -> dict:
    """Accuracy, per-class and mean IoU and F1 (Dice), balanced accuracy from a confusion matrix."""
    cm = confusion.astype(np.float64)
    tp = np.diag(cm)
    true_n = cm.sum(axis=1)
    pred_n = cm.sum(axis=0)
    union = true_n + pred_n - tp
    iou = _ratio(tp, union)
    f1 = _ratio(2 * tp, true_n + pred_n)
    recall = _ratio(tp, true_n)
    total = cm.sum()
    return {
        "acc": float(tp.sum() / total) if total else None,
        "miou": _nanmean(iou),
        "f1": _nanmean(f1),
        "bal_acc": _nanmean(recall),
        "per_class_iou": _listed(iou),
        "per_class_f1": _listed(f1),
        "per_class_recall": _listed(recall),
        "pixels": int(total),
    }


def under_predicted_share(
    level_confusion: np.ndarray, high: tuple[int, ...] = (4, 5), at_most: int = 1
) -> float | None:
    """Share of true pixels at the ``high`` levels that were predicted at a level <= ``at_most``.

    The safety figure: people or cars called safe ground. ``None`` when no such true pixel exists.
    """
    rows = level_confusion[list(high)]
    n = rows.sum()
    return float(rows[:, : at_most + 1].sum() / n) if n else None


def over_predicted_share(level_confusion: np.ndarray, safe: tuple[int, ...] = (0, 1),
                         at_least: int = 4) -> float | None:
    """Share of true pixels at the ``safe`` levels predicted at a level >= ``at_least``: the price of caution
    (landing ground lost to a conservative rule). ``None`` when no such true pixel exists."""
    rows = level_confusion[list(safe)]
    n = rows.sum()
    return float(rows[:, at_least:].sum() / n) if n else None
