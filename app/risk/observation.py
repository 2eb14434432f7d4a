"""Ground observation evidence (SORA 2.5 M1(B) operational restrictions, M1(C) ground observation): people
and vehicles seen on a class map, and a video's sampled frames over time (numpy, OpenCV and matplotlib only).

An object is an 8-connected region of its SDD class (:data:`OBSERVED`) of at least a minimum ground area
(:data:`MIN_REGION_M2`; people use :data:`app.risk.density.MIN_PERSON_M2`, as the density count does), or of
at least :data:`MIN_REGION_PX` pixels when the ground scale is unknown. These are what the model found: the
model's recall on val (in the report) says how many it misses.
"""

from __future__ import annotations

import io
import math
from collections.abc import Sequence

import cv2
import numpy as np

from app.risk.density import MIN_PERSON_M2
from app.risk.plots import pyplot
from app.risk.taxonomy import CLASS_NAMES, NUM_LEVELS

OBSERVED = {"people": "person", "cars": "car", "bicycles": "bicycle"}
"""What is counted (report key -> SDD class)."""
OBSERVED_IDS = {key: CLASS_NAMES.index(name) for key, name in OBSERVED.items()}
MIN_REGION_M2 = {"people": MIN_PERSON_M2, "cars": 1.0, "bicycles": 0.2}
"""Smallest region counted as one object (m²): a car covers ~8 m² from above, a bicycle ~1 m², a person ~0.2."""
MIN_REGION_PX = 4
"""Smallest region counted as one object without a ground scale (pixels)."""


def count_regions(class_ids: np.ndarray, class_id: int, min_px: int) -> int:
    """8-connected regions of ``class_id`` in a (H, W) class-id map with at least ``min_px`` pixels."""
    n, _, stats, _ = cv2.connectedComponentsWithStats((np.asarray(class_ids) == class_id).astype(np.uint8),
                                                      connectivity=8)
    return int((stats[1:, cv2.CC_STAT_AREA] >= max(1, min_px)).sum()) if n > 1 else 0


def min_pixels(key: str, metres_per_pixel: float | None) -> int:
    """The smallest region of ``key`` (see :data:`MIN_REGION_M2`) in pixels of a map at this scale."""
    if not metres_per_pixel:
        return MIN_REGION_PX
    return max(1, math.ceil(MIN_REGION_M2[key] / metres_per_pixel ** 2))


def observe(class_ids: np.ndarray, metres_per_pixel: float | None) -> dict:
    """People, cars and bicycles counted on a class map, with their pixel shares and the minimum region sizes."""
    ids = np.asarray(class_ids)
    total = ids.size or 1
    out: dict = {}
    for key, cid in OBSERVED_IDS.items():
        out[key] = count_regions(ids, cid, min_pixels(key, metres_per_pixel))
        out[f"{key}_share"] = float(np.count_nonzero(ids == cid)) / total
    out["min_region_px"] = {key: min_pixels(key, metres_per_pixel) for key in OBSERVED}
    return out


def timeline_summary(frames: Sequence[dict]) -> dict:
    """Over a video's sampled frames (dicts with ``t_s``, ``max_level``, ``level_shares`` (list) and optionally
    ``people``): the highest level and when, mean level shares, frames with level-5 pixels and with people,
    the most people on one frame, and when people were first and last seen."""
    if not frames:
        return {"frames": 0, "max_level": None, "t_max_level": None, "mean_level_shares": None,
                "level5_frames": 0, "people_frames": 0, "people_max": None, "t_first_people": None,
                "t_last_people": None, "t_first": None, "t_last": None}
    top = max(frames, key=lambda f: (f["max_level"], -f["t_s"]))
    shares = np.mean(np.array([f["level_shares"] for f in frames], dtype=np.float64), axis=0)
    seen = [f for f in frames if f.get("people")]
    counts = [f["people"] for f in frames if f.get("people") is not None]
    return {"frames": len(frames), "max_level": int(top["max_level"]), "t_max_level": top["t_s"],
            "mean_level_shares": [float(s) for s in shares],
            "level5_frames": sum(1 for f in frames if f["level_shares"][NUM_LEVELS - 1] > 0),
            "people_frames": len(seen), "people_max": max(counts) if counts else None,
            "t_first_people": seen[0]["t_s"] if seen else None, "t_last_people": seen[-1]["t_s"] if seen else None,
            "t_first": frames[0]["t_s"], "t_last": frames[-1]["t_s"]}


def timeline_png(t_s: Sequence[float], max_levels: Sequence[int], level_shares: Sequence[Sequence[float]],
                 colors: Sequence[Sequence[int]], people: Sequence[int | None] | None = None,
                 title: str = "") -> bytes:
    """PNG of a video's timeline: stacked level shares per sampled frame with the max level as a step line,
    and (``people`` given) people counted per frame beneath. ``colors``: the levels' RGB colours."""
    plt = pyplot()
    t = np.asarray(t_s, dtype=np.float64)
    shares = np.asarray(level_shares, dtype=np.float64).reshape(len(t), -1)
    rows = 2 if people is not None else 1
    fig, axes = plt.subplots(rows, 1, figsize=(7.0, 1.9 * rows + 0.5), sharex=True, squeeze=False,
                             gridspec_kw={"height_ratios": [3, 1.4][:rows]})
    ax = axes[0][0]
    cols = [tuple(c / 255 for c in rgb) for rgb in colors]
    if len(t) > 1:
        ax.stackplot(t, shares.T * 100, colors=cols[: shares.shape[1]], alpha=0.85,
                     labels=[str(i) for i in range(shares.shape[1])])
    else:
        bottom = 0.0
        for lv, share in enumerate(shares[0] if len(t) else []):
            ax.bar(t, share * 100, bottom=bottom, color=cols[lv], width=0.2, label=str(lv))
            bottom += share * 100
    ax.set_ylim(0, 100)
    ax.set_ylabel("level share (%)", fontsize=8)
    ax.legend(title="level", fontsize=7, title_fontsize=7, loc="upper left", bbox_to_anchor=(1.08, 1.0))
    twin = ax.twinx()
    twin.step(t, max_levels, where="mid", color="black", lw=1.4, marker="o", ms=3)
    twin.set_ylim(-0.3, NUM_LEVELS - 0.7)
    twin.set_yticks(range(NUM_LEVELS))
    twin.set_ylabel("max level", fontsize=8)
    ax.set_title(title, fontsize=9)
    if people is not None:
        pax = axes[1][0]
        pax.bar(t, [p or 0 for p in people], width=max(0.05, 0.6 * float(np.min(np.diff(t)))) if len(t) > 1
                else 0.2, color="#c0392b")
        pax.set_ylabel("people", fontsize=8)
        pax.yaxis.get_major_locator().set_params(integer=True)
    axes[-1][0].set_xlabel("video time (s)", fontsize=8)
    for row in axes:
        row[0].tick_params(labelsize=7)
        row[0].grid(alpha=0.3)
    twin.tick_params(labelsize=7)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    plt.close(fig)
    return buf.getvalue()
