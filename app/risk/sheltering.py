"""Evidence for the SORA 2.5 ground-risk mitigation M1(A) *sheltering*, from class maps (numpy only, pure).

*Structure* is the ground the segmentation model sees as buildings from above: the SDD class ``roof``
(:data:`STRUCTURE_CLASSES`); every other labelled pixel is *open ground* (roads, grass, trees, water, cars,
people ...). Unlabelled pixels (255) count as neither. Shares are of labelled pixels of one map; a flight's
share pools its maps by ground area when every map has a ground scale, else by pixels (:func:`pool`).

The *open-air assembly* check (:func:`assembly`): sheltering cannot be claimed for people gathered in the
open, so a map is flagged when its observed people density (or the density corrected by the model's person
recall) reaches :data:`ASSEMBLY_DENSITY_PER_KM2`, SORA 2.5's highest population-density band, or when it
shows at least :data:`ASSEMBLY_MIN_PEOPLE` people (a screening threshold of this tool, for a crowd in one
field of view, which needs no ground scale). Both are evidence for the operator, not a SORA determination.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from app.risk.taxonomy import CLASS_NAMES, IGNORE_INDEX

STRUCTURE_CLASSES = ("roof",)
"""SDD classes counted as sheltering structure (seen from above, a building is its roof)."""
STRUCTURE_IDS = tuple(CLASS_NAMES.index(name) for name in STRUCTURE_CLASSES)

ASSEMBLY_DENSITY_PER_KM2 = 50_000.0
"""People/km² from which a map is flagged as a possible open-air assembly: SORA 2.5's top band (> 50 000)."""
ASSEMBLY_MIN_PEOPLE = 50
"""People counted on one map from which it is flagged as a possible assembly (this tool's screening value)."""
ASSEMBLY_RULE = (f"flagged when the observed people density, or that density divided by the model's person recall "
                 f"on val, is at least {ASSEMBLY_DENSITY_PER_KM2:,.0f} people/km² (SORA 2.5's highest population "
                 f"band), or when one map shows at least {ASSEMBLY_MIN_PEOPLE} people (a screening threshold of "
                 f"this tool); people are expected counts from the calibrated P(person) (person regions of a "
                 f"certified label); a map outside the validated domain is not assessable")


@dataclass(frozen=True)
class Shelter:
    """Structure and labelled pixel counts of one class map."""

    structure_px: int
    labelled_px: int

    @property
    def structure_share(self) -> float | None:
        return self.structure_px / self.labelled_px if self.labelled_px else None

    @property
    def open_share(self) -> float | None:
        share = self.structure_share
        return None if share is None else 1.0 - share


def shelter(class_ids: np.ndarray) -> Shelter:
    """Structure (:data:`STRUCTURE_IDS`) and labelled (not 255) pixels of a (H, W) class-id map."""
    ids = np.asarray(class_ids)
    return Shelter(int(np.isin(ids, STRUCTURE_IDS).sum()), int(np.count_nonzero(ids != IGNORE_INDEX)))


def structure_share_of(class_shares: Sequence[float]) -> float:
    """Structure share from a vector of class shares (of labelled pixels, e.g. a video frame's)."""
    return float(sum(class_shares[i] for i in STRUCTURE_IDS if i < len(class_shares)))


def pool(parts: Sequence[Shelter], metres_per_pixel: Sequence[float | None] | None = None) -> dict:
    """Structure and open shares over several maps: weighted by ground area (m²) when every map has a
    metres-per-pixel scale, else by pixels. ``weighting`` says which; shares are None without labelled pixels."""
    scales = list(metres_per_pixel) if metres_per_pixel is not None else [None] * len(parts)
    if len(scales) != len(parts):
        raise ValueError("one scale per map expected")
    by_area = bool(parts) and all(s is not None and s > 0 for s in scales)
    weights = [s * s if by_area else 1.0 for s in scales]
    structure = sum(p.structure_px * w for p, w in zip(parts, weights))
    labelled = sum(p.labelled_px * w for p, w in zip(parts, weights))
    share = structure / labelled if labelled else None
    return {"maps": len(parts), "structure_share": share, "open_share": None if share is None else 1.0 - share,
            "weighting": "ground area" if by_area else "pixels",
            "structure_m2": structure if by_area else None, "open_m2": labelled - structure if by_area else None}


def assembly(people: float | None, density_per_km2: float | None, person_recall: float | None = None) -> dict:
    """The open-air assembly check of one map (see the module docstring): ``flagged`` and the ``reasons``;
    ``people`` is an expected count (or a certified label's person regions)."""
    reasons = []
    if people is not None and people >= ASSEMBLY_MIN_PEOPLE:
        reasons.append(f"{people:g} people on one map (≥ {ASSEMBLY_MIN_PEOPLE})")
    if density_per_km2 is not None:
        if density_per_km2 >= ASSEMBLY_DENSITY_PER_KM2:
            reasons.append(f"observed density {density_per_km2:,.0f} people/km² (≥ {ASSEMBLY_DENSITY_PER_KM2:,.0f})")
        elif person_recall and density_per_km2 / person_recall >= ASSEMBLY_DENSITY_PER_KM2:
            reasons.append(f"recall-corrected density {density_per_km2 / person_recall:,.0f} people/km² "
                           f"(≥ {ASSEMBLY_DENSITY_PER_KM2:,.0f})")
    return {"flagged": bool(reasons), "reasons": reasons, "assessable": True}


def not_assessable(why: str | None) -> dict:
    """The assembly check of a map it cannot judge (no ground scale, outside the validated domain): not
    flagged, and not cleared either: ``assessable`` is False and ``why`` says so."""
    return {"flagged": False, "reasons": [], "assessable": False, "why": why or "not assessable"}
