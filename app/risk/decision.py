"""The risk decision rule: from class probabilities to levels, erring on the safe side.

Plain argmax gives each pixel the level of its most probable class, so a pixel that is 40 % person and
60 % grass is called level 0. The conservative rule raises a pixel to level ``L`` when the probability
that its true level is ``L`` or higher reaches a threshold::

    level = max(argmax level, max{ L : P(level >= L) >= t_L })

with ``P(level >= L)`` the sum of the class probabilities whose table level is ``L`` or higher. Levels
without a threshold are never raised to. Properties (tested): with no thresholds it *is* argmax; it
never lowers a level below argmax; lowering any ``t_L`` can only raise levels.

**Uncertain, not raised** (``DecisionRule.style == "uncertain"``, the shipped rule from version 3): the map that
is drawn (:func:`decide`) keeps the argmax level where it is and marks a pixel the rule would raise to ``L`` as
*uncertain, treat as level L*, stored as the value ``UNCERTAIN_BASE + L`` (11..15: above 5, below 255). Its
effective level (:func:`effective_levels`, what :func:`apply_rule` returns and what hazard misses are measured
on) is ``L``, exactly as the raising rule; what changes is what grows from it: safety buffers grow around
*probable* hazards (argmax levels) only, and an uncertain pixel is neither counted as a person nor painted as
one. An argmax hazard is probable where its ``P(level >= L)`` reaches ``DecisionRule.probable``: one value for
every level, or one per level (``{"4": 0.5, "5": 0.8}``: a vehicle needs less confidence than a person to grow
its buffer). ``style == "raise"`` (the ``raised`` rule: version 2's behaviour) writes ``L`` itself, for comparison.

Rules are data (``data/decision_rule.json``, versioned like risk tables); the thresholds of the shipped
rule were chosen on val by ``groundrisk evaluate --decision-curve`` and ``bench/discrimination.py``
(docs/discrimination.md). Probabilities
come at the network's 1/4 resolution (``(C, h, w)``); only the tail planes of thresholded levels are
upsampled to the image (bilinear, half-pixel centres), so applying a rule costs a few full-size planes.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from importlib import resources
from typing import Literal, get_args

import cv2
import numpy as np

from app.errors import DomainError
from app.risk.tables import RiskTable
from app.risk.taxonomy import IGNORE_INDEX, NUM_LEVELS

UNCERTAIN_BASE = 10
"""A level-map value ``UNCERTAIN_BASE + L`` (``L`` in 1..5) means *uncertain: treat as level L*."""
STYLES = ("raise", "uncertain")


class DecisionRuleError(DomainError, ValueError):
    """A decision rule that cannot be used; the message says why."""


@dataclass(frozen=True)
class DecisionRule:
    name: str
    version: int
    thresholds: dict[int, float] = field(default_factory=dict)  # level -> t_L in (0, 1]
    note: str = ""
    style: str = "raise"  # "raise": the map holds the raised level; "uncertain": it holds UNCERTAIN_BASE + L
    probable: float | dict[int, float] | None = None  # style "uncertain": see :meth:`probable_at`

    def __hash__(self) -> int:  # thresholds (and a per-level probable) are dicts: hash their items
        probable = tuple(sorted(self.probable.items())) if isinstance(self.probable, dict) else self.probable
        return hash((self.name, self.version, tuple(sorted(self.thresholds.items())), self.style, probable))

    def probable_at(self, level: int) -> float | None:
        """The ``P(level >= L)`` an argmax hazard of level ``L`` needs to be *probable* (style ``uncertain``): the
        rule's one ``probable`` value, or its value for ``L`` when ``probable`` is per level (a level left out, or
        no ``probable``: None, every argmax pixel of that level is probable)."""
        return self.probable.get(level) if isinstance(self.probable, dict) else self.probable

    @property
    def marks_uncertain(self) -> bool:
        return self.style == "uncertain" and bool(self.thresholds)

    @property
    def is_argmax(self) -> bool:
        return not self.thresholds

    def label(self) -> str:
        if self.is_argmax:
            return f"{self.name} v{self.version}: argmax"
        ts = ", ".join(f"P(level>={lv})>={t:g}" for lv, t in sorted(self.thresholds.items(), reverse=True))
        how = "marked uncertain" if self.marks_uncertain else "raised"
        weak = ""
        if self.marks_uncertain and isinstance(self.probable, dict):
            ps = ", ".join(f"P(level>={lv})<{p:g}" for lv, p in sorted(self.probable.items(), reverse=True))
            weak = f"; hazards with {ps} uncertain"
        elif self.marks_uncertain and self.probable:
            weak = f"; hazards with P < {self.probable:g} uncertain"
        return f"{self.name} v{self.version}: argmax {how} where {ts}{weak}"

    def short(self) -> str:
        """The rule in short, for listings: ``conservative v2``."""
        return f"{self.name} v{self.version}"

    def to_dict(self) -> dict:
        return {"name": self.name, "version": self.version, "note": self.note, "style": self.style,
                "probable": ({str(k): v for k, v in sorted(self.probable.items())}
                             if isinstance(self.probable, dict) else self.probable),
                "thresholds": {str(k): v for k, v in sorted(self.thresholds.items())}, "label": self.label()}


ARGMAX = DecisionRule("argmax", 1, {}, "the most probable class's level")


def parse_probable(value: object) -> float | dict[int, float] | None:
    """A rule's ``probable`` from its JSON form: None, one number in (0, 1] for every thresholded level, or a
    mapping level -> number (``{"4": 0.5, "5": 0.8}``); anything else is a :class:`DecisionRuleError`."""
    if value is None:
        return None
    if isinstance(value, Mapping):
        try:
            per_level = {int(k): float(v) for k, v in value.items()}
        except (TypeError, ValueError):
            raise DecisionRuleError(f"probable per level must map levels to numbers, got {value!r}") from None
        return _per_level("probable", per_level)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise DecisionRuleError(f"probable must be a number or a mapping level -> number, got {value!r}")
    if not 0 < value <= 1:
        raise DecisionRuleError(f"probable must be in (0, 1], got {value}")
    return float(value)


def parse_rule(data: dict) -> DecisionRule:
    """A rule from its JSON form; refuses unknown levels, thresholds outside (0, 1] and a ``probable``
    (:func:`parse_probable`) for a level the rule has no threshold for."""
    try:
        thresholds = {int(k): float(v) for k, v in (data.get("thresholds") or {}).items()}
        rule = DecisionRule(str(data["name"]), int(data["version"]), thresholds, str(data.get("note", "")),
                            str(data.get("style", "raise")), parse_probable(data.get("probable")))
    except DecisionRuleError:
        raise
    except (KeyError, TypeError, ValueError) as exc:
        raise DecisionRuleError(f"malformed decision rule: {exc}") from None
    if rule.style not in STYLES:
        raise DecisionRuleError(f"style must be one of {', '.join(STYLES)}, got {rule.style!r}")
    _per_level("threshold", thresholds)
    for level in rule.probable if isinstance(rule.probable, dict) else ():
        if level not in thresholds:
            raise DecisionRuleError(f"probable for level {level}: the rule has no threshold for that level")
    return rule


def _per_level(what: str, values: dict[int, float]) -> dict[int, float]:
    """``values`` (level -> number), refused unless every level is 1..5 and every number in (0, 1]."""
    for level, v in values.items():
        if not 1 <= level < NUM_LEVELS:
            raise DecisionRuleError(f"{what} for level {level}: levels 1..{NUM_LEVELS - 1} only")
        if not 0 < v <= 1:
            raise DecisionRuleError(f"{what} for level {level} must be in (0, 1], got {v}")
    return values


def _shipped(name: str) -> DecisionRule:
    text = resources.files("app.risk").joinpath("data", name).read_text(encoding="utf-8")
    return parse_rule(json.loads(text))


def default_rule() -> DecisionRule:
    """The shipped conservative rule (``data/decision_rule.json``): uncertain pixels marked, not raised."""
    return _shipped("decision_rule.json")


def raised_rule() -> DecisionRule:
    """The rule before version 3 (``data/decision_rule_raised.json``): doubtful pixels raised to the level, and
    buffered as if they were that hazard; selectable for comparison."""
    return _shipped("decision_rule_raised.json")


RuleName = Literal["conservative", "raised", "argmax"]
RULE_NAMES: tuple[str, ...] = get_args(RuleName)


def rule_by_name(name: str) -> DecisionRule:
    """``conservative`` (the shipped rule), ``raised`` (its thresholds, raising: before version 3) or ``argmax``."""
    if name not in RULE_NAMES:
        raise DecisionRuleError(f"unknown decision rule {name!r}; choose one of {', '.join(RULE_NAMES)}")
    if name == "argmax":
        return ARGMAX
    return raised_rule() if name == "raised" else default_rule()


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
    return _raised(argmax_levels, _planes(tails, rule, argmax_levels.shape), rule)


def _planes(tails: np.ndarray, rule: DecisionRule, shape: tuple[int, int]) -> dict[int, np.ndarray]:
    """The tail planes of the rule's thresholded levels, upsampled (bilinear) to ``shape`` (H, W)."""
    h, w = shape
    return {lv: cv2.resize(np.ascontiguousarray(tails[lv]), (w, h), interpolation=cv2.INTER_LINEAR)
            for lv in sorted(rule.thresholds)}


def _raised(argmax_levels: np.ndarray, planes: dict[int, np.ndarray], rule: DecisionRule) -> np.ndarray:
    out = argmax_levels.copy()
    valid = argmax_levels != IGNORE_INDEX
    for level, plane in planes.items():  # ascending, so the highest level reached wins
        out[(plane >= rule.thresholds[level]) & valid & (out < level)] = level
    return out


def decide(argmax_levels: np.ndarray, tails: np.ndarray, rule: DecisionRule,
           min_areas: Mapping[int, float] | None = None) -> np.ndarray:
    """The drawn level map under ``rule``: :func:`apply_rule`, where a rule of style ``uncertain`` writes a raised
    pixel as ``UNCERTAIN_BASE + L`` (uncertain, treat as level ``L``) and keeps its argmax level visible. With
    ``rule.probable`` (one value, or one per level: :meth:`DecisionRule.probable_at`), an argmax pixel of a
    thresholded level ``L`` whose ``P(level >= L)`` is below its value is not a *probable* hazard either: it is
    marked uncertain (treat as ``L``), so no buffer grows from it. With
    ``min_areas`` (level -> pixels of this map), so is a *speck*: an 8-connected component of probable level ``L``
    smaller than ``min_areas[L]`` (a design ``bench/discrimination.py --areas`` measures; no shipped rule uses it,
    docs/discrimination.md says why)."""
    if not rule.marks_uncertain:
        return apply_rule(argmax_levels, tails, rule)
    planes = _planes(tails, rule, argmax_levels.shape)  # upsampled once for both checks
    ruled = _raised(argmax_levels, planes, rule)
    weak = ruled != argmax_levels
    for level, plane in planes.items():
        if (p := rule.probable_at(level)) is not None:
            weak |= (argmax_levels == level) & (ruled == level) & (plane < p)
    out = argmax_levels.copy()
    out[weak] = ruled[weak] + UNCERTAIN_BASE
    for level, area in sorted((min_areas or {}).items()):
        out[small_components(out == level, area)] = level + UNCERTAIN_BASE
    return out


def small_components(mask: np.ndarray, min_area: float) -> np.ndarray:
    """(H, W) bool: the pixels of ``mask``'s 8-connected components with fewer than ``min_area`` pixels."""
    if min_area <= 1 or not mask.any():
        return np.zeros(mask.shape, dtype=bool)
    _, labels, stats, _ = cv2.connectedComponentsWithStats(mask.view(np.uint8), connectivity=8)
    small = stats[:, cv2.CC_STAT_AREA] < min_area
    small[0] = False  # the background
    return small[labels]


def effective_levels(levels: np.ndarray) -> np.ndarray:
    """A drawn level map with each uncertain value ``UNCERTAIN_BASE + L`` as the level ``L`` it is treated as
    (levels and 255 unchanged): what :func:`apply_rule` gives, what hazard misses are measured on."""
    u = uncertain_mask(levels)
    return np.where(u, levels - UNCERTAIN_BASE, levels).astype(levels.dtype) if u.any() else levels


def uncertain_mask(levels: np.ndarray) -> np.ndarray:
    """(H, W) bool: the uncertain pixels of a drawn level map (values ``UNCERTAIN_BASE + 1 .. + 5``)."""
    return (levels > UNCERTAIN_BASE) & (levels < UNCERTAIN_BASE + NUM_LEVELS)


def quantize_probs(probs: np.ndarray) -> np.ndarray:
    """(C, h, w) float probabilities -> uint8 (1/255 steps) for storage; :func:`dequantize_probs` inverts it."""
    return np.clip(np.rint(probs * 255.0), 0, 255).astype(np.uint8)


def dequantize_probs(q: np.ndarray) -> np.ndarray:
    return q.astype(np.float32) / 255.0


def called_class(class_probs: np.ndarray, table: RiskTable, rule: DecisionRule, class_id: int) -> np.ndarray:
    """(h, w) bool: the cells ``rule`` calls ``class_id``: where it is the most probable class, or where its own
    probability reaches the rule's threshold for its table level (``P(person) >= t_5`` raises a cell to level 5
    for the person alone). Under argmax, and under a rule that marks such cells uncertain: the most probable class
    only (an uncertain cell is not called a person)."""
    out = np.argmax(class_probs, axis=0) == class_id
    t = rule.thresholds.get(table.levels[class_id])
    return out if t is None or rule.marks_uncertain else out | (class_probs[class_id] >= t)
