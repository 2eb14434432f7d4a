"""The ground sampling distance (GSD) of the SDD training images, estimated from the cars in their labels.

SDD gives altitudes (5-30 m) but no camera, so its GSD is derived from objects of known size: a car's
footprint seen from above is about 4.5 m x 1.8 m = 8.1 m^2. For each image, connected car components
(8-connected, at least 30 px, not touching the border) give ``sqrt(8.1 m^2 / median area)`` metres per
pixel; the percentiles over the images that have cars are the model card's ``gsd`` section::

    .venv/bin/python -m app.training.sdd_scale ../shared/data/sdd [--input-width 768]

``reference_cm_per_px`` is the median image's GSD at the network input (the image fitted to
``--input-width``): the scale at which the model saw objects in training.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import cv2
import numpy as np

from app.risk.taxonomy import CLASS_NAMES
from app.training.dataset import read_split

CAR_FOOTPRINT_M2 = 4.5 * 1.8
MIN_COMPONENT_PX = 30


def image_gsd_m(label: np.ndarray, class_id: int = CLASS_NAMES.index("car"),
                footprint_m2: float = CAR_FOOTPRINT_M2) -> float | None:
    """Metres per pixel of one id label from its whole cars, or None when it shows none."""
    n, _, stats, _ = cv2.connectedComponentsWithStats((label == class_id).astype(np.uint8), connectivity=8)
    h, w = label.shape
    areas = [a for x, y, bw, bh, a in stats[1:] if a >= MIN_COMPONENT_PX and x > 0 and y > 0
             and x + bw < w and y + bh < h]
    return float(np.sqrt(footprint_m2 / np.median(areas))) if areas else None


def estimate(root: Path, input_width: int = 768) -> dict:
    """The card's ``gsd`` figures for the SDD copy at ``root`` (train and val splits)."""
    stems = read_split(root, root / "train.txt") + read_split(root, root / "val.txt")
    gsds, width = [], None
    for stem in stems:
        label = cv2.imread(str(root / "labels" / f"{stem}.png"), cv2.IMREAD_UNCHANGED)
        width = label.shape[1]
        if (g := image_gsd_m(label)) is not None:
            gsds.append(g * 100)
    p5, p50, p95 = np.percentile(gsds, [5, 50, 95])
    return {"images_with_cars": len(gsds), "images": len(stems), "image_width_px": width,
            "native_cm_per_px": {"p5": round(p5, 3), "median": round(p50, 3), "p95": round(p95, 3)},
            "reference_cm_per_px": round(p50 * width / input_width, 3),
            "method": f"median whole-car component area in the labels vs a {CAR_FOOTPRINT_M2:g} m^2 footprint "
                      "(app/training/sdd_scale.py)"}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("data", type=Path)
    parser.add_argument("--input-width", type=int, default=768)
    args = parser.parse_args()
    print(json.dumps(estimate(args.data, args.input_width), indent=1))


if __name__ == "__main__":
    main()


BENCH_MAX_K = 4
"""bench/altitude.py measures k x k mosaics up to this k (the ground at up to 4x SDD's median GSD)."""


def card_section(est: dict, zoom_out: int = 1) -> dict:
    """The model card's ``gsd`` section from :func:`estimate`'s figures.

    ``trained_cm_per_px``: SDD's p5-p95, its upper end times ``zoom_out`` when training drew k x k mosaics
    up to k = ``zoom_out``; ``validated_cm_per_px``: from SDD's p5 up to the altitude benchmark's largest
    mosaic (``BENCH_MAX_K`` x the median).
    """
    native = est["native_cm_per_px"]
    return {"reference_cm_per_px": est["reference_cm_per_px"],
            "trained_cm_per_px": [native["p5"], round(native["p95"] * zoom_out, 3)],
            "validated_cm_per_px": [native["p5"], round(native["median"] * BENCH_MAX_K, 3)],
            "estimate": est}
