"""The validated-domain check (app/ml/domain.py): its rule, and the shipped model on val vs clearly foreign images."""

from __future__ import annotations

import cv2
import numpy as np

from app.ml.domain import check_domain, uncertainty
from app.ml.scale_policy import GsdRange, plan_scale
from tests.conftest import SDD, need_shared

RANGE = GsdRange(3.5, (0.9, 7.2))
CARD = {"threshold": 0.2}


def _probs(top: float, c: int = 4) -> np.ndarray:
    p = np.full((c, 3, 3), (1 - top) / (c - 1), np.float32)
    p[0] = top
    return p


def test_uncertainty_and_the_rule():
    assert abs(uncertainty(_probs(0.9)) - 0.1) < 1e-6
    sure, unsure = _probs(0.95), _probs(0.5)
    known = plan_scale(1500, 1000, 768, 512, 0.0175, "flight", RANGE)
    far = plan_scale(1500, 1000, 768, 512, 0.20, "flight", RANGE)
    unknown = plan_scale(1500, 1000, 768, 512, None, None, RANGE)
    assert check_domain(sure, known, CARD).in_domain is True
    out = check_domain(unsure, known, CARD)
    assert out.in_domain is False and "mean uncertainty 0.50 above 0.20" in out.summary()
    gsd = check_domain(sure, far, CARD)
    assert gsd.in_domain is False and any("outside the validated range" in r for r in gsd.reasons)
    note = check_domain(sure, unknown, CARD)
    assert note.in_domain is True and "ground scale unknown" in note.summary()
    assert check_domain(sure, unknown, None).in_domain is None  # nothing to check against


def test_shipped_model_flags_a_defocused_image_and_not_a_val_image():
    from app.imaging import read_image
    from app.ml.segmenter import Segmenter
    from app.ml.shipped import resolve_model

    sdd = need_shared(SDD)
    seg = Segmenter.from_path(resolve_model(), threads=2)
    img = read_image(sdd / "images" / f"{(sdd / 'val.txt').read_text().split()[0]}.jpg")
    assert seg.predict(img).domain.in_domain is True
    foreign = seg.predict(cv2.GaussianBlur(img, (0, 0), 8)).domain
    assert foreign.in_domain is False and "uncertainty" in foreign.reasons[0]
