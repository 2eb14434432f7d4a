"""Risk maps from class maps: table lookup, safety buffers (per-level dilation), per-level and per-class shares."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import cv2
import numpy as np

from app.risk.tables import RiskTable
from app.risk.taxonomy import IGNORE_INDEX, NUM_CLASSES, NUM_LEVELS


def risk_map(class_ids: np.ndarray, table: RiskTable) -> np.ndarray:
    """(H, W) class ids -> (H, W) uint8 risk levels; ignore pixels (255) stay 255."""
    return table.lut()[class_ids]


def fill_unlabelled(label_ids: np.ndarray, prediction_ids: np.ndarray) -> np.ndarray:
    """A correction as a map of record: its classes, and the prediction's where it left pixels unlabelled (255)."""
    return np.where(label_ids == IGNORE_INDEX, prediction_ids, label_ids)


def buffer_levels(risk: np.ndarray, radii: Mapping[int, float]) -> np.ndarray:
    """Grow each level ``L`` of ``radii`` by a disc of ``radii[L]`` pixels (rounded; 0 or less: not grown).

    Where grown areas overlap, the higher level wins; a pixel never ends below its own level and unlabelled
    pixels stay unlabelled. Levels are processed from the top down, so each dilation sees the original areas
    of its level.
    """
    valid = risk != IGNORE_INDEX
    out = risk.copy()
    for level in sorted(radii, reverse=True):
        radius = int(round(radii[level]))
        if radius <= 0:
            continue
        mask = (risk == level).astype(np.uint8)
        if not mask.any():
            continue
        yy, xx = np.ogrid[-radius : radius + 1, -radius : radius + 1]
        disc = (xx * xx + yy * yy <= radius * radius).astype(np.uint8)  # exact Euclidean disc
        grown = cv2.dilate(mask, disc).astype(bool)
        out[grown & valid & (out < level)] = level
    return out


def level_shares(risk: np.ndarray) -> list[float]:
    """Share of labelled pixels at each level 0..5 (ignore pixels excluded); zeros when nothing is labelled."""
    counts = np.bincount(risk.ravel(), minlength=256)[:NUM_LEVELS].astype(np.float64)
    total = counts.sum()
    return (counts / total).tolist() if total else [0.0] * NUM_LEVELS


def class_shares(class_ids: np.ndarray) -> list[float]:
    """Share of labelled pixels of each SDD class (ignore pixels excluded)."""
    counts = np.bincount(class_ids.ravel(), minlength=256)[:NUM_CLASSES].astype(np.float64)
    total = counts.sum()
    return (counts / total).tolist() if total else [0.0] * NUM_CLASSES


def fold_class_shares(class_shares: Sequence[float], levels: Sequence[int]) -> list[float]:
    """Level shares 0..5 from per-class shares under a table's ``levels`` (class id -> level): argmax's shares
    without the map. The timeline page folds frames the same way (``static/js/timeline_logic.js``
    ``levelShares``, kept in step by ``tests/test_parity.py``)."""
    out = [0.0] * NUM_LEVELS
    for share, level in zip(class_shares, levels):
        if 0 <= level < NUM_LEVELS:
            out[level] += share
    return out
