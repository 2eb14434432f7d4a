"""Review priority of a prediction (issue 17): where an annotator's look is worth most.

From the class probabilities at their stored resolution, per pixel:

- ``u = 1 - max_c p_c``: how unsure the model is (the domain check's uncertainty, :mod:`app.ml.domain`);
- ``w = 1 + HIGH_WEIGHT * high + FLIP_WEIGHT * flip``: ``high`` where the argmax or the decision rule puts the
  pixel at level 4-5 (people, vehicles: the errors that matter most), ``flip`` where the decision rule changes
  the argmax level (the model's own doubt decides the map there).

``score = mean(u * w) / (1 + HIGH_WEIGHT + FLIP_WEIGHT)`` lies in [0, 1). Ignoring ``w`` it is the domain
score; with it, an image whose doubt sits on people and vehicles ranks above one unsure about grass and
trees. ``high_doubt = mean(u * P(level >= 4))`` is the doubt about ground that may hold people or vehicles
alone; it does not depend on the argmax, so it also counts the people and vehicles a prediction may have
missed (the corrections bench ranks by it as its ``safety`` strategy, bench/corrections.py).

``class_doubt`` splits the mean uncertainty over the classes by their probabilities (``mean(u * p_c)``, summing
to ``uncertainty``): what a batch of images to correct covers (:func:`balanced_order`, the gallery's walk "for
retraining": in turn the highest ``high_doubt`` and the image that adds most doubt of classes not yet covered;
bench/corrections.py measures it as its ``balanced`` strategy).

The **regions** that drive the score are the connected parts of the pixels whose ``u * w`` is in the top
decile (and at least ``MIN_CELL``), largest contribution first, as boxes in relative image coordinates with
their share of the image's total ``u * w``, and what they hold: the mean top-1 probability (``confidence``) and
the share at level 4-5 (``high_share``) of their cells. The viewer's region buttons and the mask editor's ``n``
walk them in this order.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from app.risk.decision import DecisionRule, apply_rule, tail_probabilities
from app.risk.tables import RiskTable

HIGH_WEIGHT = 1.0
FLIP_WEIGHT = 1.0
HIGH_LEVEL = 4
MIN_CELL = 0.1  # a region's cells carry at least this u * w (e.g. u = 0.1 at level 0-3, no flip)
MAX_REGIONS = 5


@dataclass(frozen=True)
class ReviewScore:
    score: float
    uncertainty: float  # the unweighted mean u
    high_share: float  # share of pixels at level 4-5 (argmax or rule)
    flip_share: float  # share of pixels whose level the rule changes
    high_doubt: float  # mean of u * P(level >= 4): doubt about possible people and vehicles
    regions: list[dict] = field(default_factory=list)  # {x, y, w, h} in [0, 1], share, confidence, high_share
    class_doubt: tuple[float, ...] = ()  # per class mean(u * p_c)

    def to_dict(self) -> dict:
        return {"score": round(self.score, 4), "uncertainty": round(self.uncertainty, 4),
                "high_share": round(self.high_share, 4), "flip_share": round(self.flip_share, 4),
                "high_doubt": round(self.high_doubt, 4), "regions": self.regions,
                "class_doubt": [round(d, 6) for d in self.class_doubt],
                "weights": {"high": HIGH_WEIGHT, "flip": FLIP_WEIGHT}}


def cell_scores(class_probs: np.ndarray, table: RiskTable, rule: DecisionRule
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(u * w, u, high, flip, P(level >= 4)) per cell of (C, h, w) class probabilities under ``table`` and
    ``rule``."""
    u = (1.0 - class_probs.max(axis=0)).astype(np.float32)
    argmax = table.lut()[np.argmax(class_probs, axis=0)]
    tails = tail_probabilities(class_probs, table)
    ruled = apply_rule(argmax, tails, rule)
    high = (argmax >= HIGH_LEVEL) | (ruled >= HIGH_LEVEL)
    flip = ruled != argmax
    w = 1.0 + HIGH_WEIGHT * high + FLIP_WEIGHT * flip
    return u * w, u, high, flip, tails[HIGH_LEVEL]


def review_score(class_probs: np.ndarray, table: RiskTable, rule: DecisionRule) -> ReviewScore:
    """The review priority of one prediction's (C, h, w) class probabilities (module docstring)."""
    cells, u, high, flip, p_high = cell_scores(class_probs, table, rule)
    return ReviewScore(float(cells.mean() / (1.0 + HIGH_WEIGHT + FLIP_WEIGHT)), float(u.mean()),
                       float(high.mean()), float(flip.mean()), float((u * p_high).mean()),
                       regions(cells, u=u, high=high), tuple(float(d) for d in class_doubt(class_probs, u)))


def class_doubt(class_probs: np.ndarray, u: np.ndarray | None = None) -> np.ndarray:
    """(C,) doubt per class of (C, h, w) probabilities: ``mean(u * p_c)`` with ``u = 1 - max p`` (or the given
    ``u``); sums to the mean uncertainty."""
    u = 1.0 - class_probs.max(axis=0) if u is None else u
    return (class_probs * u).reshape(class_probs.shape[0], -1).mean(axis=1)


def balanced_order(scores, doubts: np.ndarray, n: int | None = None) -> list[int]:
    """Up to ``n`` (default all) row indices, taking in turn the highest of ``scores`` not yet taken (ties: the
    earlier row) and the row of ``doubts`` (images x classes) with the largest gain in ``sum_c sqrt(share of all
    rows' doubt of class c taken so far)`` (diminishing returns per class, every class alike); so every prefix
    is half (rounded up) by score and half for class coverage."""
    doubts = np.asarray(doubts, dtype=float).reshape(len(scores), -1)
    share = doubts / np.maximum(doubts.sum(axis=0), 1e-12)
    by_score = sorted(range(len(share)), key=lambda i: -scores[i])
    taken: list[int] = []
    total = np.zeros(share.shape[1])
    while len(taken) < (len(share) if n is None else min(n, len(share))):
        if len(taken) % 2 == 0:
            taken.append(next(i for i in by_score if i not in taken))
        else:
            gain = (np.sqrt(total + share) - np.sqrt(total)).sum(axis=1)
            gain[taken] = -np.inf
            taken.append(int(np.argmax(gain)))
        total += share[taken[-1]]
    return taken


def regions(cells: np.ndarray, limit: int = MAX_REGIONS, *, u: np.ndarray | None = None,
            high: np.ndarray | None = None) -> list[dict]:
    """Boxes (relative x, y, w, h) of the connected top-decile cells of ``cells`` (u * w), by contribution, with
    their ``share`` of the total u * w; given the same grid's ``u`` and ``high`` (:func:`cell_scores`), also the
    mean confidence ``1 - u`` and the level 4-5 share of each region's cells (not of its whole box)."""
    total = float(cells.sum())
    if total <= 0:
        return []
    cut = max(float(np.quantile(cells, 0.9)), MIN_CELL)
    hot = (cells >= cut).astype(np.uint8)
    n, lab, stats, _ = cv2.connectedComponentsWithStats(hot, connectivity=8)
    if n <= 1:
        return []
    labels = lab.ravel()
    sums = np.bincount(labels, weights=cells.ravel(), minlength=n)[1:]
    area = stats[1:, cv2.CC_STAT_AREA]
    u_sums = None if u is None else np.bincount(labels, weights=u.ravel(), minlength=n)[1:]
    high_counts = None if high is None else np.bincount(labels, weights=high.ravel(), minlength=n)[1:]
    h, w = cells.shape
    out = []
    for k in np.argsort(-sums, kind="stable")[:limit]:
        x, y, bw, bh, _ = stats[k + 1]
        region = {"x": round(x / w, 4), "y": round(y / h, 4), "w": round(bw / w, 4), "h": round(bh / h, 4),
                  "share": round(float(sums[k]) / total, 4)}
        if u_sums is not None:
            region["confidence"] = round(1.0 - float(u_sums[k]) / area[k], 4)
        if high_counts is not None:
            region["high_share"] = round(float(high_counts[k]) / area[k], 4)
        out.append(region)
    return out
