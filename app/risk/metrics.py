"""Segmentation metrics from a confusion matrix, for classes and for risk levels, and :func:`zone_hits`: proposed
landing zones checked against a true risk map.

``confusion[t, p]`` counts pixels of true class ``t`` predicted as ``p`` (ignore-index pixels are never
counted). Rule for means: a class that is absent from both truth and prediction (its row and column are
all zero) has an undefined IoU/F1/recall and is left out of every mean; it is reported as ``None`` per
class. Balanced accuracy is the mean recall over classes present in the truth.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping

import numpy as np

from app.risk.taxonomy import IGNORE_INDEX, NUM_LEVELS
from app.risk.zone_params import check_integer, check_number
from app.risk.zones import Zone, level_map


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


def _zone_xyr(z: object) -> tuple[float, float, float]:
    if isinstance(z, Mapping):
        return float(z["x"]), float(z["y"]), float(z["radius_px"])
    return float(z.x), float(z.y), float(z.radius_px)  # type: ignore[attr-defined]


def zone_hits(zones: Iterable[Zone | Mapping], true_risk: np.ndarray, k: int = 2,
              class_map: np.ndarray | None = None, margin_px: float = 1.0) -> dict:
    """How many proposed zones contain or touch true ground of level >= ``k`` (evaluation against labels).

    A zone *hits* when a true pixel of level ``k..5`` lies within ``radius_px + margin_px`` of its centre
    (``margin_px = 1`` makes a 4-neighbour of the disc count as touching); unknown truth (255) never hits.
    Returns ``{"k", "top1": {"zones", "hits", "share"}, "top5": {...}, "zones": [{"rank", "x", "y", "hit",
    "levels", "class_ids"}]}``; ``share`` is None without zones; ``class_ids`` (offending SDD ids) only with
    a ``class_map``. Zones may be :class:`Zone` objects or their ``to_dict()`` form.
    """
    k = check_integer("k", k, 0, NUM_LEVELS)
    margin = check_number("margin_px", margin_px)
    truth = level_map(true_risk)
    if class_map is not None:
        class_map = np.asarray(class_map)
        if class_map.shape != truth.shape:
            raise ValueError(f"class map shape {class_map.shape} differs from the risk map's {truth.shape}")
    h, w = truth.shape
    bad = (truth >= k) & (truth < NUM_LEVELS)
    rows = []
    for rank, z in enumerate(zones, start=1):
        x, y, r = _zone_xyr(z)
        rr = r + margin
        x0, x1 = max(0, math.floor(x - rr)), min(w, math.floor(x + rr) + 1)
        y0, y1 = max(0, math.floor(y - rr)), min(h, math.floor(y + rr) + 1)
        row = {"rank": rank, "x": x, "y": y, "hit": False, "levels": []}
        if class_map is not None:
            row["class_ids"] = []
        if x0 < x1 and y0 < y1:
            yy, xx = np.mgrid[y0:y1, x0:x1]
            inside = ((xx - x) ** 2 + (yy - y) ** 2 <= rr * rr) & bad[y0:y1, x0:x1]
            if inside.any():
                row["hit"] = True
                row["levels"] = sorted(int(v) for v in np.unique(truth[y0:y1, x0:x1][inside]))
                if class_map is not None:
                    row["class_ids"] = sorted(int(v) for v in np.unique(class_map[y0:y1, x0:x1][inside]))
        rows.append(row)

    def summary(n: int) -> dict:
        top = rows[:n]
        hits = sum(r["hit"] for r in top)
        return {"zones": len(top), "hits": hits, "share": hits / len(top) if top else None}

    return {"k": k, "top1": summary(1), "top5": summary(5), "zones": rows}
