"""The risk decision rule: from class probabilities to levels, erring on the safe side.

Plain argmax gives each pixel the level of its most probable class, so a pixel that is 40 % person and
60 % grass is called level 0. The conservative rule raises a pixel to level ``L`` when the probability
that its true level is ``L`` or higher reaches a threshold::

    level = max(argmax level, max{ L : P(level >= L) >= t_L })

with ``P(level >= L)`` the sum of the class probabilities whose table level is ``L`` or higher. Levels
without a threshold are never raised to. Properties (tested): with no thresholds it *is* argmax; it
never lowers a level below argmax; lowering any ``t_L`` can only raise levels.

Rules are data (``data/decision_rule.json``, versioned like risk tables); the thresholds of the shipped
rule were chosen on val by ``groundrisk evaluate --decision-curve`` (see the README). Probabilities
come at the network's 1/4 resolution (``(C, h, w)``); only the tail planes of thresholded levels are
upsampled to the image (bilinear, half-pixel centres), so applying a rule costs a few full-size planes.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from importlib import resources
from typing import Literal, get_args

import cv2
import numpy as np

from app.errors import DomainError
from app.risk.tables import RiskTable
from app.risk.taxonomy import IGNORE_INDEX, NUM_LEVELS


class DecisionRuleError(DomainError, ValueError):
    """A decision rule that cannot be used; the message says why."""


@dataclass(frozen=True)
class DecisionRule:
    name: str
    version: int
    thresholds: dict[int, float] = field(default_factory=dict)  # level -> t_L in (0, 1]
    note: str = ""

    def __hash__(self) -> int:  # thresholds is a dict: hash its items (rules key layer caches)
        return hash((self.name, self.version, tuple(sorted(self.thresholds.items()))))

    @property
    def is_argmax(self) -> bool:
        return not self.thresholds

    def label(self) -> str:
        if self.is_argmax:
            return f"{self.name} v{self.version}: argmax"
        ts = ", ".join(f"P(level>={lv})>={t:g}" for lv, t in sorted(self.thresholds.items(), reverse=True))
        return f"{self.name} v{self.version}: argmax raised where {ts}"

    def short(self) -> str:
        """The rule in short, for listings: ``conservative v2``."""
        return f"{self.name} v{self.version}"

    def to_dict(self) -> dict:
        return {"name": self.name, "version": self.version, "note": self.note,
                "thresholds": {str(k): v for k, v in sorted(self.thresholds.items())}, "label": self.label()}


ARGMAX = DecisionRule("argmax", 1, {}, "the most probable class's level")


def parse_rule(data: dict) -> DecisionRule:
    """A rule from its JSON form; refuses unknown levels and thresholds outside (0, 1]."""
    try:
        thresholds = {int(k): float(v) for k, v in (data.get("thresholds") or {}).items()}
        rule = DecisionRule(str(data["name"]), int(data["version"]), thresholds, str(data.get("note", "")))
    except (KeyError, TypeError, ValueError) as exc:
        raise DecisionRuleError(f"malformed decision rule: {exc}") from None
    for level, t in thresholds.items():
        if not 1 <= level < NUM_LEVELS:
            raise DecisionRuleError(f"threshold for level {level}: levels 1..{NUM_LEVELS - 1} only")
        if not 0 < t <= 1:
            raise DecisionRuleError(f"threshold for level {level} must be in (0, 1], got {t}")
    return rule


def default_rule() -> DecisionRule:
    """The shipped conservative rule (``data/decision_rule.json``)."""
    text = resources.files("app.risk").joinpath("data", "decision_rule.json").read_text(encoding="utf-8")
    return parse_rule(json.loads(text))


RuleName = Literal["conservative", "argmax"]
RULE_NAMES: tuple[str, ...] = get_args(RuleName)


def rule_by_name(name: str) -> DecisionRule:
    """``conservative`` (the shipped rule) or ``argmax``."""
    if name not in RULE_NAMES:
        raise DecisionRuleError(f"unknown decision rule {name!r}; choose one of {', '.join(RULE_NAMES)}")
    return ARGMAX if name == "argmax" else default_rule()


def tail_probabilities(class_probs: np.ndarray, table: RiskTable) -> np.ndarray:
    """(C, h, w) class probabilities -> (L, h, w) float32 ``P(level >= L)`` under ``table``."""
    levels = np.asarray(table.levels)
    per_level = np.stack([class_probs[levels == lv].sum(axis=0) for lv in range(NUM_LEVELS)])
    return np.cumsum(per_level[::-1], axis=0)[::-1].astype(np.float32)


def apply_rule(argmax_levels: np.ndarray, tails: np.ndarray, rule: DecisionRule) -> np.ndarray:
    """Levels under ``rule``: ``argmax_levels`` (H, W) raised where the upsampled ``tails`` reach a threshold.

    ``tails`` is :func:`tail_probabilities` at any resolution of the same image; ignore pixels stay 255.
    """
    if rule.is_argmax:
        return argmax_levels
    h, w = argmax_levels.shape
    out = argmax_levels.copy()
    valid = argmax_levels != IGNORE_INDEX
    for level in sorted(rule.thresholds):  # ascending, so the highest level reached wins
        plane = cv2.resize(np.ascontiguousarray(tails[level]), (w, h), interpolation=cv2.INTER_LINEAR)
        raise_to = (plane >= rule.thresholds[level]) & valid & (out < level)
        out[raise_to] = level
    return out


def quantize_probs(probs: np.ndarray) -> np.ndarray:
    """(C, h, w) float probabilities -> uint8 (1/255 steps) for storage; :func:`dequantize_probs` inverts it."""
    return np.clip(np.rint(probs * 255.0), 0, 255).astype(np.uint8)


def dequantize_probs(q: np.ndarray) -> np.ndarray:
    return q.astype(np.float32) / 255.0


def probs_levels(class_probs: np.ndarray, table: RiskTable, rule: DecisionRule) -> np.ndarray:
    """(C, h, w) class probabilities -> (h, w) uint8 levels under ``table`` and ``rule`` at the probabilities' own
    resolution: the most probable class's level, raised where ``P(level >= L) >= t_L`` (the risk layer's rule
    without upsampling: the cheap form for summaries such as a gallery's level shares)."""
    argmax = table.lut()[np.argmax(class_probs, axis=0)]
    return apply_rule(argmax, tail_probabilities(class_probs, table), rule)


def called_class(class_probs: np.ndarray, table: RiskTable, rule: DecisionRule, class_id: int) -> np.ndarray:
    """(h, w) bool: the cells ``rule`` calls ``class_id``: where it is the most probable class, or where its own
    probability reaches the rule's threshold for its table level (``P(person) >= t_5`` raises a cell to level 5
    for the person alone). Under argmax: the most probable class only."""
    out = np.argmax(class_probs, axis=0) == class_id
    t = rule.thresholds.get(table.levels[class_id])
    return out if t is None else out | (class_probs[class_id] >= t)
