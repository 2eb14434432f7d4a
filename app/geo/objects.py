"""Probable people and vehicles of one map as objects to place on the ground: one per probable component.

A component is an 8-connected region of an observed class (:data:`app.risk.observation.OBSERVED`: person, car,
bicycle) whose pixels are *probable* at that class's table level: the drawn level map **before** the safety
buffers holds the level itself there (an uncertain pixel, value ``UNCERTAIN_BASE + L``, is not a probable
hazard: :mod:`app.risk.decision`), of at least the class's minimum ground area
(:data:`app.risk.observation.MIN_REGION_M2`). Each object gives its centroid (image pixels, continuous: the
top-left corner of the image is 0, 0), class, level, pixel and ground area, the mean probability of its class on
its pixels and, for a person, the **expected count** on its pixels with its interval: the P(person) mass of the
probability cells under the component (each pixel weighs the probability of its cell) through
:func:`app.risk.density.expected_people`. The objects' counts add up to less than the image's expected people,
whose P(person) mass outside probable components counts too. Vehicles get no expected count (the density model
knows a person's ground footprint only), said in ``count_note``.

Pure numpy / OpenCV: no web, no database.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

from app.risk.decision import DecisionRule
from app.risk.density import expected_people
from app.risk.maps import drawn_levels, grown_box
from app.risk.observation import OBSERVED_IDS, min_pixels
from app.risk.tables import RiskTable
from app.risk.taxonomy import CLASS_NAMES, PERSON_CLASS_ID

NOT_ASSESSABLE = "outside the model's validated domain: not assessable here"
VEHICLE_NOTE = "a vehicle region: no expected count (the density model knows a person's ground footprint only)"
KINDS = {"people": "person", "cars": "vehicle", "bicycles": "vehicle"}
"""What an observed class is on the map."""


def _cell_weights(rows: np.ndarray, cols: np.ndarray, image_shape: tuple[int, int],
                  cells: tuple[int, int]) -> np.ndarray:
    """(h, w) share of each probability cell covered by the pixels (``rows``, ``cols``) of an (H, W) image."""
    (hh, ww), (h, w) = image_shape, cells
    counts = np.zeros((h, w), np.float64)
    np.add.at(counts, (rows * h // hh, cols * w // ww), 1.0)
    return counts / (hh * ww / (h * w))


def _component(key: str, cid: int, level: int, rows: np.ndarray, cols: np.ndarray, shape: tuple[int, int],
               metres_per_pixel: float, probs: np.ndarray | None, person_prob: np.ndarray | None,
               no_count: str | None) -> dict:
    """The object of one probable component of class ``cid``, its pixels at (``rows``, ``cols``) of the (H, W) map
    (:func:`probable_objects`); its centroid is OpenCV's on the whole map: the exact sum of coordinates over the
    count."""
    pixels = len(rows)
    obj = {"kind": KINDS[key], "class": CLASS_NAMES[cid], "class_id": cid, "level": level,
           "x": round(int(cols.sum()) / pixels + 0.5, 2), "y": round(int(rows.sum()) / pixels + 0.5, 2),
           "pixels": pixels, "area_m2": round(pixels * metres_per_pixel ** 2, 4), "mean_p": None,
           "expected": None, "count_note": None}
    if probs is not None:
        wts = _cell_weights(rows, cols, shape, probs.shape[1:])
        obj["mean_p"] = round(float((probs[cid] * wts).sum() / wts.sum()), 4)
    if cid != PERSON_CLASS_ID:
        obj["count_note"] = VEHICLE_NOTE
    elif no_count is not None or person_prob is None:
        obj["count_note"] = no_count or "no probabilities: no expected count"
    else:
        wts = _cell_weights(rows, cols, shape, person_prob.shape)
        got = expected_people(person_prob * wts, shape, metres_per_pixel, inside=wts > 0)
        obj["expected"] = {k2: v for k2, v in got.to_dict().items() if k2 in
                           ("expected", "low", "high", "person_m2", "footprint_m2")}
    return obj


def _bands(mask: np.ndarray) -> list[tuple[slice, slice]]:
    """Boxes, top to bottom, that hold every True pixel of the bool (H, W) ``mask`` and no 8-connected component
    across two: the map cut at each even row next to a row without a True pixel, each band shrunk to the bounding
    box of its pixels started on an even row and column (:func:`app.risk.maps.grown_box`). OpenCV's 8-connected
    labelling numbers components by the first 2 x 2 block of each in raster order, so labelling these boxes in
    turn numbers them as the whole map does."""
    empty = ~mask.any(axis=1)
    even = np.arange(2, mask.shape[0], 2)
    cuts = even[empty[even - 1] | empty[even]].tolist()
    out = []
    for y0, y1 in zip([0, *cuts], [*cuts, mask.shape[0]]):
        if not empty[y0:y1].all():
            rows, cols = grown_box(mask[y0:y1], 0, even=True)
            out.append((slice(rows.start + y0, rows.stop + y0), cols))
    return out


def probable_objects(ids: np.ndarray, levels: np.ndarray, table_levels: Sequence[int], metres_per_pixel: float,
                     probs: np.ndarray | None = None, person_prob: np.ndarray | None = None,
                     no_count: str | None = None) -> list[dict]:
    """The probable objects of a map (module docstring), largest first.

    ``ids`` (H, W) class ids and ``levels`` the drawn levels before buffers, of the same map; ``table_levels`` the
    risk table's level per class; ``probs`` (C, h, w) class probabilities (their mean over each component;
    None: not given); ``person_prob`` (h', w') the P(person) the expected count is taken from (the model's, or a
    map of record's: :func:`app.risk.density.record_person_prob`); None, or ``no_count`` given (why, e.g.
    :data:`NOT_ASSESSABLE`): no expected count, ``count_note`` says why. Each class is labelled on the boxes of
    :func:`_bands`, which find the same components in the same order as the whole map."""
    if not metres_per_pixel > 0:
        raise ValueError("metres_per_pixel must be positive")
    shape = ids.shape
    out: list[dict] = []
    for key, cid in OBSERVED_IDS.items():
        level = int(table_levels[cid])
        mask = (ids == cid) & (levels == level)
        for box in _bands(mask):
            n, labels, stats, _ = cv2.connectedComponentsWithStats(mask[box].view(np.uint8), connectivity=8)
            for k in range(1, n):
                x, y, w, h, pixels = (int(v) for v in stats[k])
                if pixels < min_pixels(key, metres_per_pixel):
                    continue
                rows, cols = np.nonzero(labels[y:y + h, x:x + w] == k)
                rows, cols = rows + (y + box[0].start), cols + (x + box[1].start)
                out.append(_component(key, cid, level, rows, cols, shape, metres_per_pixel, probs, person_prob,
                                      no_count))
    return sorted(out, key=lambda o: -o["pixels"])


def assessed_objects(class_ids: np.ndarray, tails: np.ndarray | None, probs: np.ndarray | None, table: RiskTable,
                     rule: DecisionRule, metres_per_pixel: float, in_domain: bool | None,
                     seen: np.ndarray | None = None) -> list[dict]:
    """The probable objects of a fresh assessment (``groundrisk predict``: :class:`app.prediction.RiskResult`'s
    class ids, tails and probabilities): the levels ``rule`` draws before buffers, the model's P(person) (times
    ``seen``, the share of each probability cell inside an orthomosaic, when given); outside the validated domain
    (``in_domain`` False) without expected counts (:data:`NOT_ASSESSABLE`)."""
    levels = drawn_levels(class_ids, table, tails, rule)
    person = None if probs is None else probs[PERSON_CLASS_ID] * (1.0 if seen is None else seen)
    return probable_objects(class_ids, levels, table.levels, metres_per_pixel, probs, person,
                            NOT_ASSESSABLE if in_domain is False else None)
