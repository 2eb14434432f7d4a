"""Confidence calibration by temperature scaling (Guo et al., 2017), and the expected calibration error.

A network's softmax is usually over-confident. One scalar ``T`` divides the logits (``softmax(z / T)``):
the argmax, so every class/risk metric, is unchanged, while the probabilities become honest. ``T`` is
fitted on labelled pixels (at the logits' 1/4 resolution) by minimising the negative log-likelihood,
a convex problem in ``1/T``, solved by golden-section search over ``log T``. ``groundrisk calibrate``
fits it on val and stores it in the model card's ``calibration`` section, where the segmenter reads it.

The expected calibration error (ECE) bins pixels by their top probability and averages
``|accuracy - confidence|`` over the bins, weighted by their pixel counts.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from app.risk.taxonomy import IGNORE_INDEX


def sample_pixels(logits: np.ndarray, label: np.ndarray, n: int, rng: np.random.Generator,
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Up to ``n`` random labelled pixels of one image: ((k, C) logits, (k,) class ids).

    ``label`` (full resolution) is resized to the logits' grid by nearest neighbour; ignore pixels drop.
    """
    c, h, w = logits.shape
    small = cv2.resize(label, (w, h), interpolation=cv2.INTER_NEAREST).ravel()
    keep = np.flatnonzero(small != IGNORE_INDEX)
    pick = rng.choice(keep, size=min(n, keep.size), replace=False) if keep.size else keep
    return logits.reshape(c, -1)[:, pick].T.astype(np.float32), small[pick].astype(np.int64)


def _log_softmax(z: np.ndarray) -> np.ndarray:
    z = z - z.max(axis=1, keepdims=True)
    return z - np.log(np.exp(z).sum(axis=1, keepdims=True))


def nll(logits: np.ndarray, labels: np.ndarray, temperature: float) -> float:
    """Mean negative log-likelihood of ``labels`` under ``softmax(logits / temperature)``."""
    return float(-_log_softmax(logits / temperature)[np.arange(labels.size), labels].mean())


def fit_temperature(logits: np.ndarray, labels: np.ndarray, bounds: tuple[float, float] = (0.05, 20.0),
                    iters: int = 60) -> float:
    """The temperature in ``bounds`` minimising :func:`nll` (golden-section search over log T)."""
    if labels.size == 0:
        raise ValueError("no labelled pixels to calibrate on")
    lo, hi = math.log(bounds[0]), math.log(bounds[1])
    g = (math.sqrt(5) - 1) / 2
    a, b = hi - g * (hi - lo), lo + g * (hi - lo)
    fa, fb = nll(logits, labels, math.exp(a)), nll(logits, labels, math.exp(b))
    for _ in range(iters):
        if fa < fb:
            hi, b, fb = b, a, fa
            a = hi - g * (hi - lo)
            fa = nll(logits, labels, math.exp(a))
        else:
            lo, a, fa = a, b, fb
            b = lo + g * (hi - lo)
            fb = nll(logits, labels, math.exp(b))
    return math.exp((lo + hi) / 2)


def calibration_error(logits: np.ndarray, labels: np.ndarray, temperature: float = 1.0, bins: int = 15) -> dict:
    """``{"ece", "bins": [{"lower", "upper", "confidence", "accuracy", "count"}...]}`` of top-1 probabilities."""
    logp = _log_softmax(logits / temperature)
    conf = np.exp(logp.max(axis=1))
    correct = logp.argmax(axis=1) == labels
    edges = np.linspace(0, 1, bins + 1)
    which = np.clip(np.digitize(conf, edges[1:-1]), 0, bins - 1)
    rows, ece = [], 0.0
    for b in range(bins):
        sel = which == b
        count = int(sel.sum())
        acc = float(correct[sel].mean()) if count else None
        mean_conf = float(conf[sel].mean()) if count else None
        if count:
            ece += count / conf.size * abs(acc - mean_conf)
        rows.append({"lower": float(edges[b]), "upper": float(edges[b + 1]), "confidence": mean_conf,
                     "accuracy": acc, "count": count})
    return {"ece": ece, "bins": rows}
