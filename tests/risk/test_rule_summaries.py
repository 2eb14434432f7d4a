"""The decision rule applied at the probabilities' own resolution (no upsampling), on arrays: what it raises, marks
uncertain and calls a person."""

from __future__ import annotations

import numpy as np

from app.risk.decision import (
    ARGMAX,
    UNCERTAIN_BASE,
    apply_rule,
    called_class,
    decide,
    default_rule,
    effective_levels,
    raised_rule,
    tail_probabilities,
)
from app.risk.maps import class_shares, fold_class_shares, level_shares, risk_map, uncertain_share
from app.risk.tables import default_table
from app.risk.taxonomy import NUM_CLASSES, NUM_LEVELS, PERSON_CLASS_ID

GRASS = 3


def probs_levels(p: np.ndarray, table, rule) -> np.ndarray:
    """The drawn levels of (C, h, w) probabilities at their own resolution (:func:`decide` on the argmax levels)."""
    return decide(table.lut()[np.argmax(p, axis=0)], tail_probabilities(p, table), rule)


def _probs(seed: int = 0, h: int = 12, w: int = 16) -> np.ndarray:
    rng = np.random.default_rng(seed)
    p = rng.dirichlet(np.full(NUM_CLASSES, 0.2), (h, w)).astype(np.float32)
    return np.moveaxis(p, -1, 0)


def test_argmax_rule_is_the_most_probable_class_level():
    p, table = _probs(), default_table()
    assert np.array_equal(probs_levels(p, table, ARGMAX), table.lut()[np.argmax(p, axis=0)])
    assert np.array_equal(called_class(p, table, ARGMAX, PERSON_CLASS_ID), np.argmax(p, axis=0) == PERSON_CLASS_ID)


def test_the_rule_raises_at_the_probabilities_resolution_and_never_lowers():
    p, table, rule = _probs(1), default_table(), raised_rule()
    argmax = probs_levels(p, table, ARGMAX)
    ruled = probs_levels(p, table, rule)
    assert (ruled >= argmax).all() and (ruled > argmax).any()
    assert np.array_equal(ruled, apply_rule(argmax, tail_probabilities(p, table), rule))  # same size: no resampling


def test_people_the_rule_calls():
    p = np.zeros((NUM_CLASSES, 2, 2), np.float32)
    p[GRASS] = 1.0
    p[GRASS, 0, 0], p[PERSON_CLASS_ID, 0, 0] = 0.9, 0.1  # argmax grass, but 10 % person
    p[GRASS, 1, 1], p[PERSON_CLASS_ID, 1, 1] = 0.99, 0.01  # under the shipped threshold (0.05)
    table, rule = default_table(), raised_rule()
    assert probs_levels(p, table, ARGMAX).max() == 0
    assert probs_levels(p, table, rule).tolist() == [[5, 0], [0, 0]]
    assert called_class(p, table, rule, PERSON_CLASS_ID).tolist() == [[True, False], [False, False]]
    assert level_shares(probs_levels(p, table, rule))[5] == 0.25


def test_folding_class_shares_is_counting_the_risk_map():
    ids = np.random.default_rng(2).integers(0, NUM_CLASSES, (30, 40)).astype(np.uint8)
    table = default_table()
    assert np.allclose(fold_class_shares(class_shares(ids), table.levels), level_shares(risk_map(ids, table)))


def test_the_shipped_rule_marks_what_the_raising_rule_raises_as_uncertain():
    p, table = _probs(1), default_table()
    argmax, raised = probs_levels(p, table, ARGMAX), probs_levels(p, table, raised_rule())
    drawn = probs_levels(p, table, default_rule())
    flipped = raised != argmax
    assert flipped.any()
    assert np.array_equal(drawn[flipped], raised[flipped] + UNCERTAIN_BASE)  # uncertain, treat as the raised level
    tails, rule = tail_probabilities(p, table), default_rule()
    needs = np.array([rule.probable_at(lv) or 0.0 for lv in range(NUM_LEVELS)])[argmax]  # one value or per level
    weak = ~flipped & np.isin(argmax, [4, 5]) & (np.take_along_axis(tails, argmax[None].astype(int), 0)[0]
                                                 < needs)  # an argmax hazard, but not a probable one
    assert weak.any() and np.array_equal(drawn[weak], argmax[weak] + UNCERTAIN_BASE)
    assert np.array_equal(drawn[~flipped & ~weak], argmax[~flipped & ~weak])  # probable: the argmax level stays
    assert np.array_equal(effective_levels(drawn), raised)  # hazard misses are measured as before
    assert np.array_equal(effective_levels(drawn), apply_rule(argmax, tail_probabilities(p, table), default_rule()))


def test_an_uncertain_cell_is_not_a_person_nor_a_level_5_share():
    p = np.zeros((NUM_CLASSES, 2, 2), np.float32)
    p[GRASS] = 1.0
    p[GRASS, 0, 0], p[PERSON_CLASS_ID, 0, 0] = 0.9, 0.1  # argmax grass, 10 % person: uncertain, treat as 5
    table, rule = default_table(), default_rule()
    drawn = probs_levels(p, table, rule)
    assert drawn.tolist() == [[UNCERTAIN_BASE + 5, 0], [0, 0]]
    assert not called_class(p, table, rule, PERSON_CLASS_ID).any()
    assert level_shares(drawn)[5] == 0 and level_shares(drawn)[0] == 0.75
    assert uncertain_share(drawn) == 0.25
