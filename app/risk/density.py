"""Observed people density, mapped to the SORA 2.5 population-density bands.

Two counts. :func:`expected_people` (what the SORA sections and the report use) is the **expected count** from
the calibrated probabilities: the expected person area ``sum P(person) x cell area`` at the image's ground scale
divided by a person's footprint (:data:`PERSON_FOOTPRINT_M2`, measured on SDD's train labels), with an
interval from the spread of that footprint between images; pixels a decision rule merely *raised* add only their
probability, never a whole person. :func:`count_people` counts connected regions of the person class of a class
mask (a reviewed label: the truth of record).

An observation, not SORA's figure: SORA's density is the maximum over the operational area from an
authoritative source; a snapshot of one flight can only support or question it. Images without a ground
scale are left out (no area). The count is of what the model found: its person recall on val says how many
person pixels it misses, so the estimate divided by that recall is given beside the raw one.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from app.risk.taxonomy import PERSON_CLASS_ID

MIN_PERSON_M2 = 0.05
"""Smallest region counted as a person (m²): a person seen from above covers ~0.1-0.3 m²; less is noise."""
BANDS = ((5, "< 5"), (50, "< 50"), (500, "< 500"), (5_000, "< 5 000"), (50_000, "< 50 000"))
"""SORA 2.5 population-density bands (people/km², upper bounds, exclusive); above the last: "> 50 000"."""
WARNING = ("observed in these images only: SORA's population density is the maximum over the operational area "
           "from an authoritative source, not a snapshot of one flight")


def band(density_per_km2: float) -> str:
    """The SORA 2.5 band of a density (people/km²): "< 5" up to 4.99..., "< 50" from 5, ..., "> 50 000"."""
    for upper, label in BANDS:
        if density_per_km2 < upper:
            return label
    return "> 50 000"


PERSON_FOOTPRINT_M2 = 0.86
"""Ground area per counted person (m²): on SDD's 320 train labels at the median ground scale (1.79 cm/px), the
median over images with people of (labelled person area / person regions of at least MIN_PERSON_M2); groups
standing together merge into one region, so this is larger than one body's ~0.2 m²."""
FOOTPRINT_RANGE_M2 = (0.26, 3.82)
"""The 10th and 90th percentiles of that per-image area per person: the interval of an expected count is
``area / 3.82 .. area / 0.26`` (bench/discrimination.py --footprint prints all three from the labels)."""


@dataclass(frozen=True)
class ExpectedPeople:
    """The expected number of people on one map (``expected``) with its interval, from the expected person
    area ``person_m2``; ``area_km2`` is the ground the map covers."""

    expected: float
    low: float
    high: float
    person_m2: float
    area_km2: float

    @property
    def density_per_km2(self) -> float:
        return self.expected / self.area_km2 if self.area_km2 > 0 else 0.0

    @property
    def count(self) -> float:
        return self.expected

    def to_dict(self) -> dict:
        return {"expected": round(self.expected, 2), "low": round(self.low, 2), "high": round(self.high, 2),
                "person_m2": round(self.person_m2, 3), "area_km2": self.area_km2,
                "density_per_km2": self.density_per_km2, "footprint_m2": PERSON_FOOTPRINT_M2}


def expected_people(person_prob: np.ndarray, image_shape: tuple[int, int], metres_per_pixel: float,
                    inside: np.ndarray | None = None) -> ExpectedPeople:
    """Expected people on an image of ``image_shape`` (H, W) px at ``metres_per_pixel`` from the calibrated
    ``person_prob`` (any resolution of that image, e.g. the stored 1/4-resolution probabilities); with
    ``inside`` (bool, ``person_prob``'s shape, e.g. the cells inside an operational volume) only those cells
    count and the area is theirs."""
    if not metres_per_pixel > 0:
        raise ValueError("metres_per_pixel must be positive")
    h, w = image_shape
    cell_m2 = h * w / person_prob.size * metres_per_pixel ** 2
    prob = np.asarray(person_prob, dtype=np.float64)
    cells = prob.size if inside is None else int(np.count_nonzero(inside))
    person_m2 = float(prob.sum() if inside is None else prob[inside].sum()) * cell_m2
    lo_fp, hi_fp = FOOTPRINT_RANGE_M2
    return ExpectedPeople(person_m2 / PERSON_FOOTPRINT_M2, person_m2 / hi_fp, person_m2 / lo_fp, person_m2,
                          cells * cell_m2 / 1e6)


def record_person_prob(person_prob: np.ndarray, fixed: np.ndarray, fixed_person: np.ndarray) -> np.ndarray:
    """P(person) of a map of record at the probabilities' resolution: the model's where no reviewed pixel lies,
    certainty on the ``fixed`` pixels (bool, full resolution: a reviewed label's changed pixels), 1 where they
    are ``fixed_person``; area-weighted per cell, so the expected person area is exact."""
    h, w = person_prob.shape
    share = cv2.resize(fixed.astype(np.float32), (w, h), interpolation=cv2.INTER_AREA)
    person = cv2.resize((fixed & fixed_person).astype(np.float32), (w, h), interpolation=cv2.INTER_AREA)
    return person_prob * (1.0 - share) + person


@dataclass(frozen=True)
class PeopleCount:
    people: int
    area_km2: float
    min_region_px: int

    @property
    def density_per_km2(self) -> float:
        return self.people / self.area_km2 if self.area_km2 > 0 else 0.0

    @property
    def count(self) -> float:
        return float(self.people)

    @property
    def low(self) -> float:
        return float(self.people)

    @property
    def high(self) -> float:
        return float(self.people)


def count_people(class_ids: np.ndarray, metres_per_pixel: float, min_person_m2: float = MIN_PERSON_M2,
                 inside: np.ndarray | None = None) -> PeopleCount:
    """People in a (H, W) class-id mask whose pixels are ``metres_per_pixel`` on the ground: 8-connected
    regions of the person class of at least ``min_person_m2``; the area is the whole image's, or with ``inside``
    (bool, the mask's shape) only those pixels count: regions are cut at its edge and the area is theirs."""
    if not metres_per_pixel > 0:
        raise ValueError("metres_per_pixel must be positive")
    min_px = max(1, int(np.ceil(min_person_m2 / metres_per_pixel ** 2)))
    person = class_ids == PERSON_CLASS_ID
    if inside is not None:
        person &= inside
    n, _, stats, _ = cv2.connectedComponentsWithStats(person.astype(np.uint8), connectivity=8)
    people = int((stats[1:, cv2.CC_STAT_AREA] >= min_px).sum()) if n > 1 else 0
    pixels = class_ids.size if inside is None else int(np.count_nonzero(inside))
    return PeopleCount(people, pixels * metres_per_pixel ** 2 / 1e6, min_px)


def summary(counts: list[PeopleCount | ExpectedPeople], recall: float | None) -> dict:
    """People, area, density and band over ``counts`` (a flight's images with a scale: expected counts, or the
    regions of certified labels), with the interval of the expected counts, the estimate corrected by the model's
    person ``recall`` on val (None: unknown) and the SORA warning."""
    people = sum(c.count for c in counts)
    area = sum(c.area_km2 for c in counts)
    density = people / area if area > 0 else None
    corrected = density / recall if density is not None and recall else None
    return {"images": len(counts), "people": round(people, 2), "people_low": round(sum(c.low for c in counts), 2),
            "people_high": round(sum(c.high for c in counts), 2), "area_km2": area, "density_per_km2": density,
            "band": band(density) if density is not None else None, "person_recall": recall,
            "density_recall_corrected": corrected,
            "band_recall_corrected": band(corrected) if corrected is not None else None, "warning": WARNING}
