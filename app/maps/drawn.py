"""The one way from a class map to the risk levels the product draws: :func:`levels` (the table's levels,
decided by the rule with the class probabilities, grown by the safety buffers), over
:func:`app.risk.maps.drawn_levels`. The viewer's layers, the shares and the zone search all draw with it."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from app.risk.decision import ARGMAX, DecisionRule, tail_probabilities
from app.risk.maps import drawn_levels
from app.risk.tables import RiskTable


def levels(ids: np.ndarray, probs: np.ndarray | None, table: RiskTable, rule: DecisionRule = ARGMAX,
           radii: Mapping[int, float] | None = None, fixed: np.ndarray | None = None) -> np.ndarray:
    """Risk levels of class map ``ids`` under ``table`` and ``rule`` with the (C, h, w) class probabilities
    ``probs`` (any resolution; argmax when None or under argmax), except on the ``fixed`` pixels (a reviewed
    label's changed ones), grown by the safety-buffer ``radii`` (level -> px at this map's size)."""
    tails = None if probs is None or rule.is_argmax else tail_probabilities(probs, table)
    return drawn_levels(ids, table, tails, rule, radii, fixed)
