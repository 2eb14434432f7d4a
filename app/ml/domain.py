"""Validated-domain check: is this image like those the model was validated on?

Two kinds of evidence, both available at prediction time:

- **ground scale**: a known GSD outside the card's validated range, or a plan whose scale had to be
  capped (:mod:`app.ml.scale_policy`), means objects do not appear at a validated scale;
- **uncertainty**: the mean over the image of ``1 - top-1 calibrated probability`` (at the logits' 1/4
  resolution). On SDD val it is about 0.11; on frames of a highway junction flown far higher, or on SDD
  mosaics seen from 3-4x the altitude, it is 0.3-0.5. The threshold is the 95th percentile of val images
  (``bench/domain.py --write-card`` sets it in the card's ``domain`` section and measures how well the
  score separates val from clearly out-of-domain images: AUROC in docs/bench/domain.md).

An unknown GSD alone does not flag an image (the uncertainty still can), but it is said in the notes.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from app.ml.scale_policy import ScalePlan


def uncertainty(probs: np.ndarray) -> float:
    """Mean ``1 - max_c p_c`` of (C, h, w) class probabilities."""
    return float(1.0 - probs.max(axis=0).mean())


@dataclass(frozen=True)
class DomainCheck:
    score: float  # mean uncertainty
    threshold: float | None
    in_domain: bool | None  # None: the card sets no threshold and the scale says nothing
    reasons: list[str] = field(default_factory=list)  # why it is outside
    notes: list[str] = field(default_factory=list)  # what could not be checked

    def summary(self) -> str:
        if self.in_domain is False:
            return "outside the validated domain: " + "; ".join(self.reasons)
        head = "within the validated domain" if self.in_domain else "validated domain not checked"
        return head + (f" ({'; '.join(self.notes)})" if self.notes else "")

    def to_dict(self) -> dict:
        return {**asdict(self), "score": round(self.score, 4), "summary": self.summary()}


def check_domain(probs: np.ndarray, plan: ScalePlan | None, domain: dict | None) -> DomainCheck:
    """The check of one image from its probabilities, its scale plan and the card's ``domain`` section."""
    return check_score(uncertainty(probs), plan, domain)


def check_score(score: float, plan: ScalePlan | None, domain: dict | None) -> DomainCheck:
    """The check of an input whose mean uncertainty ``score`` was measured elsewhere (an orthomosaic's, on its
    confidence COG: app/services/orthomosaics.py), by the same rule and wording as :func:`check_domain`."""
    threshold = float(domain["threshold"]) if domain and domain.get("threshold") is not None else None
    reasons, notes = [], []
    if threshold is not None and score > threshold:
        reasons.append(f"mean uncertainty {score:.2f} above {threshold:.2f} (95th percentile of val)")
    if plan is not None and plan.status == "known":
        if plan.in_validated_range is False:
            reasons.append(f"GSD {plan.gsd_cm:.3g} cm/px outside the validated range")
        if plan.capped:
            reasons.append(f"scale capped ({plan.capped})")
    elif plan is not None and plan.status == "unknown":
        notes.append("ground scale unknown")
    if threshold is None:
        notes.append("the model card sets no uncertainty threshold")
    checked = threshold is not None or (plan is not None and plan.status == "known")
    return DomainCheck(score, threshold, (not reasons) if (checked or reasons) else None, reasons, notes)
