"""Which of two level-map values is worse, and level maps brought down to fewer cells by keeping the worst one.

A level map (``NAME.risk.png``, a risk COG) holds a level ``L`` (0..5, probable), an uncertain value
``UNCERTAIN_BASE + L`` ("treat as L", :mod:`app.risk.decision`) or 255 (nodata). Ranked by :data:`SEVERITY`: the
higher level it is treated as wins, a probable ``L`` over an uncertain ``L``, and nodata loses to everything. A
map shown or stored at fewer cells (a COG's overviews, a zoomed-out tile, a coarse mosaic) keeps the worst value
of each block, so a hazard smaller than a cell is never sampled away.
"""

from __future__ import annotations

import numpy as np

from app.risk.decision import UNCERTAIN_BASE
from app.risk.taxonomy import IGNORE_INDEX, NUM_LEVELS


def _severity() -> np.ndarray:
    """(256,) rank of each level-map value: 2 L + 1 for a probable L, 2 L for an uncertain L, -1 for nodata."""
    rank = np.full(256, -1, np.int16)
    rank[:NUM_LEVELS] = 2 * np.arange(NUM_LEVELS) + 1
    rank[UNCERTAIN_BASE + 1:UNCERTAIN_BASE + NUM_LEVELS] = 2 * np.arange(1, NUM_LEVELS)
    return rank


SEVERITY = _severity()


def _values_by_rank() -> np.ndarray:
    """The level-map value of each :data:`SEVERITY` rank (index rank + 1; rank -1, nodata: ``IGNORE_INDEX``)."""
    out = np.full(int(SEVERITY.max()) + 2, IGNORE_INDEX, np.uint8)
    for value in np.flatnonzero(SEVERITY >= 0):
        out[SEVERITY[value] + 1] = value
    return out


VALUE_BY_RANK = _values_by_rank()
"""Inverse of :data:`SEVERITY`, shifted by one: ``VALUE_BY_RANK[SEVERITY[v] + 1] == v`` (0: nodata)."""


def worst(current: np.ndarray, new: np.ndarray) -> np.ndarray:
    """``current`` with each cell the worse of it and ``new``, in place."""
    take = SEVERITY[new] > SEVERITY[current]
    current[take] = new[take]
    return current


def worst_halve(values: np.ndarray, ranks: np.ndarray) -> np.ndarray:
    """An (h, w) map halved to (ceil(h / 2), ceil(w / 2)): each cell the value of highest ``ranks[value]`` (a (256,)
    rank per value: a level map's :data:`SEVERITY`) among the 2 x 2 cells it covers (those inside the map at an odd
    edge; the top-left one of a tie)."""
    best = values[::2, ::2].copy()
    best_rank = ranks[best]
    for dy, dx in ((0, 1), (1, 0), (1, 1)):
        part = values[dy::2, dx::2]
        h, w = part.shape
        rank = ranks[part]
        take = rank > best_rank[:h, :w]
        np.copyto(best[:h, :w], part, where=take)
        np.copyto(best_rank[:h, :w], rank, where=take)
    return best


def worst_reduce(values: np.ndarray, ranks: np.ndarray, factor: int) -> np.ndarray:
    """An (h, w) map brought down by ``factor`` (a power of two) with :func:`worst_halve`: each cell the value of
    highest rank in the ``factor`` x ``factor`` block it covers, to (ceil(h / factor), ceil(w / factor))."""
    if factor < 1 or factor & (factor - 1):
        raise ValueError(f"a map is reduced by a power of two, not by {factor}")
    while factor > 1:
        values, factor = worst_halve(values, ranks), factor // 2
    return values


def worst_pool(levels: np.ndarray, height: int, width: int) -> np.ndarray:
    """An (H, W) level map brought down to ``height`` x ``width`` (no larger than it): each cell the worst value of
    its block (rows ``i * H // height`` up to the next one, columns alike), ``IGNORE_INDEX`` where its block holds
    no level."""
    h, w = levels.shape
    if height > h or width > w:
        raise ValueError(f"a {w}x{h} map cannot be pooled up to {width}x{height}")
    rows, cols = np.arange(height) * h // height, np.arange(width) * w // width
    rank = np.maximum.reduceat(np.maximum.reduceat(SEVERITY[levels], rows, axis=0), cols, axis=1)
    return VALUE_BY_RANK[rank + 1]
