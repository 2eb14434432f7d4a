"""Risk maps from class maps: table lookup, safety buffers (per-level dilation), per-level and per-class shares.

Level maps may hold *uncertain* values (``UNCERTAIN_BASE + L``, :mod:`app.risk.decision`): buffers never grow
from them, and level shares count them in no level (:func:`uncertain_share` gives their share)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import cv2
import numpy as np

from app.risk.decision import ARGMAX, UNCERTAIN_BASE, DecisionRule, decide, effective_levels
from app.risk.tables import RiskTable
from app.risk.taxonomy import IGNORE_INDEX, NUM_CLASSES, NUM_LEVELS


def risk_map(class_ids: np.ndarray, table: RiskTable) -> np.ndarray:
    """(H, W) class ids -> (H, W) uint8 risk levels; ignore pixels (255) stay 255."""
    return table.lut()[class_ids]


def drawn_levels(class_ids: np.ndarray, table: RiskTable, tails: np.ndarray | None = None,
                 rule: DecisionRule = ARGMAX, radii: Mapping[int, float] | None = None,
                 fixed: np.ndarray | None = None, min_areas: Mapping[int, float] | None = None) -> np.ndarray:
    """The risk map as the product draws it (viewer layer, ``NAME.risk.png``, shares, zone search): the table
    levels of ``class_ids``, decided by ``rule`` with the tail probabilities ``tails`` (any resolution; argmax
    without them; with ``min_areas``, level -> px at this map's size, a probable hazard must be a component of
    that many pixels: :func:`app.risk.decision.decide`) except on the ``fixed`` pixels (bool; a reviewed label's
    changed pixels: their class is the record, not a probability), grown by the safety-buffer ``radii``
    (level -> px at this map's size)."""
    levels = risk_map(class_ids, table)
    out = levels
    if tails is not None and not rule.is_argmax:
        out = decide(levels, tails, rule, min_areas)
        if fixed is not None:
            out[fixed] = levels[fixed]
    return buffer_levels(out, radii) if radii else out


def fill_unlabelled(label_ids: np.ndarray, prediction_ids: np.ndarray) -> np.ndarray:
    """A correction as a map of record: its classes, and the prediction's where it left pixels unlabelled (255)."""
    return np.where(label_ids == IGNORE_INDEX, prediction_ids, label_ids)


def buffer_levels(risk: np.ndarray, radii: Mapping[int, float]) -> np.ndarray:
    """Grow each level ``L`` of ``radii`` by a disc of ``radii[L]`` pixels (rounded; 0 or less: not grown).

    Where grown areas overlap, the higher level wins; a pixel never ends below its own level and unlabelled
    pixels stay unlabelled. Levels are processed from the top down, so each dilation sees the original areas
    of its level. Only *probable* pixels of a level grow (value ``L`` itself); an uncertain pixel
    (``UNCERTAIN_BASE + L``) grows nothing, and inside a buffer of a level above the one it is treated as it
    takes that buffer's level. Each dilation runs on the boxes of :func:`grown_boxes` (the level's pixels grown by
    the radius and a pixel): no pixel outside them lies within the radius of the level, so the result is the same.
    """
    out = risk.copy()
    for level in sorted(radii, reverse=True):
        radius = int(round(radii[level]))
        if radius <= 0:
            continue
        mask = risk == level
        for box in grown_boxes(mask, radius + 1):
            part = out[box]  # a view: the grown pixels land in ``out``
            # effective_levels(out) is the levels below with the buffers above applied, so the higher level wins
            grown = within(mask[box], radius) & (risk[box] != IGNORE_INDEX) & (effective_levels(part) < level)
            part[grown] = level
    return out


def grown_box(mask: np.ndarray, grow: int, even: bool = False) -> tuple[slice, slice] | None:
    """The bounding box of the True pixels of the bool (H, W) ``mask`` grown by ``grow`` px on every side and
    clipped to the map, as (rows, cols) slices; None when it holds none. ``even``: the box starts at an even row
    and column (OpenCV's 8-connected labelling scans 2 x 2 blocks, so a box aligned with them numbers the
    components in the same order as the whole map)."""
    x, y, w, h = cv2.boundingRect(mask.view(np.uint8))
    if w == 0 or h == 0:
        return None
    y0, x0 = max(y - grow, 0), max(x - grow, 0)
    if even:
        y0, x0 = y0 - y0 % 2, x0 - x0 % 2
    return slice(y0, min(y + h + grow, mask.shape[0])), slice(x0, min(x + w + grow, mask.shape[1]))


def grown_boxes(mask: np.ndarray, grow: int) -> list[tuple[slice, slice]]:
    """Disjoint boxes (as :func:`grown_box` gives) that hold every pixel within ``grow`` px (Chebyshev) of a True
    pixel of the bool (H, W) ``mask``: its bounding box grown by ``grow``, cut where more than ``2 * grow`` rows
    or columns in a row hold no True pixel (a recursive XY cut), so that scattered pixels need not cover the map.
    [] when it holds none."""
    out, todo = [], [(0, 0, mask)]
    while todo:
        y0, x0, part = todo.pop()
        for axis in (0, 1):
            lines = np.flatnonzero(part.any(axis=1 - axis))
            if not lines.size:
                break
            gaps = np.flatnonzero(np.diff(lines) > 2 * grow + 1)
            if gaps.size:  # cut in the middle of the first wide gap
                cut = int(lines[gaps[0]] + lines[gaps[0] + 1]) // 2
                if axis == 0:
                    todo += [(y0, x0, part[:cut]), (y0 + cut, x0, part[cut:])]
                else:
                    todo += [(y0, x0, part[:, :cut]), (y0, x0 + cut, part[:, cut:])]
                break
        else:
            ys, xs = grown_box(part, grow)  # a cut leaves over ``grow`` empty lines on each side: no clip lost
            out.append((slice(ys.start + y0, ys.stop + y0), slice(xs.start + x0, xs.stop + x0)))
    return out


def distance_to(mask: np.ndarray) -> np.ndarray:
    """(H, W) float32 exact Euclidean distance (px) from every pixel to the nearest True pixel of the bool
    ``mask`` (which must hold one)."""
    return cv2.distanceTransform((~mask).view(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)


def within(mask: np.ndarray, radius: int) -> np.ndarray:
    """(H, W) bool: pixels within Euclidean distance ``radius`` (an integer, px) of a True pixel of ``mask``: the
    dilation by the exact disc ``x² + y² <= radius²``, from one distance transform (its cost does not grow with
    the radius)."""
    if not mask.any():
        return np.zeros(mask.shape, dtype=bool)
    # d² is an integer: sqrt(r² + 1) - r > 1e-4 for every radius below 5000 px
    return distance_to(mask) <= radius + 1e-4


def level_shares(risk: np.ndarray) -> list[float]:
    """Share of labelled pixels at each level 0..5 (ignore pixels excluded; uncertain pixels count in the total
    and in no level, so the shares sum to ``1 - uncertain_share``); zeros when nothing is labelled."""
    counts = np.bincount(risk.ravel(), minlength=256).astype(np.float64)
    total = counts.sum() - counts[IGNORE_INDEX]
    return (counts[:NUM_LEVELS] / total).tolist() if total else [0.0] * NUM_LEVELS


def uncertain_level_shares(risk: np.ndarray) -> list[float]:
    """Share of labelled pixels that are uncertain, treated as each level 0..5 (0 is never treated as)."""
    counts = np.bincount(risk.ravel(), minlength=256).astype(np.float64)
    total = counts.sum() - counts[IGNORE_INDEX]
    return (counts[UNCERTAIN_BASE:UNCERTAIN_BASE + NUM_LEVELS] / total).tolist() if total else [0.0] * NUM_LEVELS


def uncertain_share(risk: np.ndarray) -> float:
    """Share of labelled pixels that are uncertain (values ``UNCERTAIN_BASE + 1 .. + 5``; ignore excluded)."""
    return float(sum(uncertain_level_shares(risk)[1:]))


def class_shares(class_ids: np.ndarray) -> list[float]:
    """Share of labelled pixels of each SDD class (ignore pixels excluded)."""
    counts = np.bincount(class_ids.ravel(), minlength=256)[:NUM_CLASSES].astype(np.float64)
    total = counts.sum()
    return (counts / total).tolist() if total else [0.0] * NUM_CLASSES


def fold_class_shares(class_shares: Sequence[float], levels: Sequence[int]) -> list[float]:
    """Level shares 0..5 from per-class shares under a table's ``levels`` (class id -> level): argmax's shares
    without the map. The timeline page folds frames the same way (``static/js/timeline_logic.js``
    ``levelShares``, kept in step by ``tests/ml/test_parity.py``)."""
    out = [0.0] * NUM_LEVELS
    for share, level in zip(class_shares, levels):
        if 0 <= level < NUM_LEVELS:
            out[level] += share
    return out
