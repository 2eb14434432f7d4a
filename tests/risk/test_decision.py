"""The conservative decision rule (app/risk/decision.py) and temperature calibration (app/ml/calibration.py)."""

from __future__ import annotations

import numpy as np
import pytest

from app.ml.calibration import calibration_error, fit_temperature, nll
from app.risk.decision import (
    ARGMAX,
    DecisionRule,
    DecisionRuleError,
    apply_rule,
    default_rule,
    parse_rule,
    tail_probabilities,
)
from app.risk.maps import risk_map
from app.risk.tables import default_table
from app.risk.taxonomy import NUM_CLASSES

TABLE = default_table()


def _probs(seed: int = 0, h: int = 12, w: int = 16) -> np.ndarray:
    rng = np.random.default_rng(seed)
    z = rng.normal(0, 2, (NUM_CLASSES, h, w)).astype(np.float32)
    e = np.exp(z - z.max(0))
    return e / e.sum(0)


def _argmax_levels(probs: np.ndarray) -> np.ndarray:
    return risk_map(probs.argmax(0).astype(np.uint8), TABLE)


def test_tails_are_cumulative_level_probabilities():
    probs = _probs()
    tails = tail_probabilities(probs, TABLE)
    assert np.allclose(tails[0], 1.0, atol=1e-5)
    assert (np.diff(tails, axis=0) <= 1e-6).all()  # P(level >= L) falls with L
    person = TABLE.levels.index(5) if TABLE.levels.count(5) == 1 else None
    assert person is not None and np.allclose(tails[5], probs[person])


def test_argmax_rule_is_argmax_and_no_rule_lowers_a_level():
    probs = _probs(1)
    base = _argmax_levels(probs)
    tails = tail_probabilities(probs, TABLE)
    assert (apply_rule(base, tails, ARGMAX) == base).all()
    for t in (0.9, 0.5, 0.2, 0.05):
        assert (apply_rule(base, tails, DecisionRule("c", 1, {4: t, 5: t})) >= base).all()


def test_rule_is_monotone_in_its_thresholds():
    probs = _probs(2)
    base, tails = _argmax_levels(probs), tail_probabilities(probs, TABLE)
    previous = base
    for t in (0.9, 0.6, 0.4, 0.2, 0.1, 0.01):
        out = apply_rule(base, tails, DecisionRule("c", 1, {3: t, 4: t, 5: t}))
        assert (out >= previous).all()
        previous = out
    assert (previous > base).any()


def test_a_forty_percent_person_is_called_a_person():
    probs = np.zeros((NUM_CLASSES, 1, 1), np.float32)
    probs[3], probs[15] = 0.6, 0.4  # grass 60 %, person 40 %
    base = _argmax_levels(probs)
    assert base[0, 0] == 0
    tails = tail_probabilities(probs, TABLE)
    assert apply_rule(base, tails, DecisionRule("c", 1, {5: 0.3}))[0, 0] == 5
    assert apply_rule(base, tails, DecisionRule("c", 1, {5: 0.5}))[0, 0] == 0


def test_shipped_rule_and_bad_rules():
    rule = default_rule()
    assert rule.thresholds and set(rule.thresholds) <= {1, 2, 3, 4, 5} and "P(level>=5)" in rule.label()
    with pytest.raises(DecisionRuleError, match="levels 1..5"):
        parse_rule({"name": "x", "version": 1, "thresholds": {"7": 0.2}})
    with pytest.raises(DecisionRuleError, match=r"in \(0, 1\]"):
        parse_rule({"name": "x", "version": 1, "thresholds": {"5": 0}})
    with pytest.raises(DecisionRuleError, match="malformed"):
        parse_rule({"version": 1})


def test_temperature_fit_recovers_a_known_temperature():
    rng = np.random.default_rng(0)
    n, c, true_t = 40000, 6, 2.5
    logits = rng.normal(0, 3, (n, c)).astype(np.float32)
    p = np.exp(logits / true_t)
    p /= p.sum(1, keepdims=True)
    labels = np.array([rng.choice(c, p=row) for row in p])  # labels drawn from softmax(logits / 2.5)
    t = fit_temperature(logits, labels)
    assert t == pytest.approx(true_t, rel=0.05)
    assert nll(logits, labels, t) < nll(logits, labels, 1.0)
    assert calibration_error(logits, labels, t)["ece"] < 0.02 < calibration_error(logits, labels, 1.0)["ece"]


def test_predict_writes_the_rules_risk_map_and_names_the_rule(tmp_path, tiny_model, rgb_image):
    import json

    import cv2

    from app.cli import main

    img = tmp_path / "a.png"
    cv2.imwrite(str(img), rgb_image[:, :, ::-1])
    maps = {}
    for name, extra in (("argmax", ["--rule", "argmax"]), ("shipped", [])):
        assert main(["predict", str(img), "--out", str(tmp_path / name), "--model", str(tiny_model), *extra]) == 0
        info = json.loads((tmp_path / name / "a.json").read_text())
        maps[name] = cv2.imread(str(tmp_path / name / "a.risk.png"), cv2.IMREAD_UNCHANGED)
        assert info["decision_rule"]["name"] == ("argmax" if name == "argmax" else default_rule().name)
    assert (maps["shipped"] >= maps["argmax"]).all() and (maps["shipped"] > maps["argmax"]).any()
