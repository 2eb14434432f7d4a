"""One image through the whole pipeline (segment, risk, render) and the files ``groundrisk predict`` writes.

Per input ``NAME``: ``NAME.class.png`` (ids), ``NAME.class.color.png``, ``NAME.risk.png`` (levels under the
decision rule, :mod:`app.risk.decision`: 0..5 the probable level, 11..15 *uncertain, treat as level value - 10*,
255 unknown),
``NAME.risk.color.png``, ``NAME.overlay.jpg``, ``NAME.confidence.png`` (0..255 = softmax 0..1),
``NAME.confidence.color.png`` (heat map) and ``NAME.json`` (provenance, shares, timings, landing zones).
With landing zones in the JSON (``landing_zones``, best first, input-image pixels) they are drawn on the overlay.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from app.ml.domain import DomainCheck
from app.ml.scale_policy import ScalePlan
from app.ml.segmenter import Segmenter
from app.risk.buffers import NONE as NO_BUFFERS
from app.risk.buffers import SafetyBuffers
from app.risk.decision import ARGMAX, DecisionRule, tail_probabilities
from app.risk.maps import class_shares, drawn_levels, level_shares, risk_map, uncertain_share
from app.risk.render import (
    colorize_classes,
    colorize_levels,
    confidence_heatmap,
    draw_zones,
    encode_jpeg,
    encode_png,
    overlay,
    quantize_confidence,
)
from app.risk.scale import GroundScale
from app.risk.tables import RiskTable
from app.risk.taxonomy import CLASS_NAMES, LEVELS
from app.risk.zone_params import ZoneParams
from app.risk.zones import find_zones, search_info


@dataclass
class RiskResult:
    class_ids: np.ndarray
    confidence: np.ndarray
    risk: np.ndarray
    timings_ms: dict[str, float]
    plan: ScalePlan | None = None
    rule: DecisionRule = ARGMAX
    argmax_level_shares: list[float] | None = None  # before the rule (and the buffers)
    domain: DomainCheck | None = None
    buffers: dict | None = None  # SafetyBuffers.to_dict() at this image's scale
    probs: np.ndarray | None = None  # (C, h, w) class probabilities at the network's resolution
    tails: np.ndarray | None = None  # (L, h, w) P(level >= L) under the table: the zone search's doubt


def plan_for(segmenter: Segmenter, width: int, height: int, scale: GroundScale | None) -> ScalePlan:
    """The segmenter's scale plan for an image of (width, height) with ground ``scale`` (or None)."""
    return segmenter.plan(width, height, scale.metres_per_pixel if scale else None, scale.source if scale else None)


def assess(image: np.ndarray, segmenter: Segmenter, table: RiskTable, scale: GroundScale | None = None,
           rule: DecisionRule = ARGMAX, buffers: SafetyBuffers = NO_BUFFERS) -> RiskResult:
    """Segment ``image`` (at the working scale its ground ``scale`` calls for, when known) and map it to risk
    levels under the decision ``rule``, then grow them by the safety ``buffers`` (metres at a known scale,
    else their pixel fallback)."""
    seg = segmenter.predict(image, plan_for(segmenter, image.shape[1], image.shape[0], scale))
    t0 = time.perf_counter()
    argmax = risk_map(seg.class_ids, table)
    mpp = scale.metres_per_pixel if scale else None
    tails = tail_probabilities(seg.probs, table)
    risk = drawn_levels(seg.class_ids, table, tails, rule, buffers.radii_px(mpp))
    timings = {**seg.timings_ms, "risk": (time.perf_counter() - t0) * 1e3}
    return RiskResult(seg.class_ids, seg.confidence, risk, timings, seg.plan, rule, level_shares(argmax), seg.domain,
                      buffers.to_dict(mpp), seg.probs, tails)


def landing_zones(result: RiskResult, params: ZoneParams, scale: GroundScale | None = None) -> dict:
    """``{"landing_zones": [...best first...], "landing_zone_search": search_info}`` for one result.

    Zones are searched on the written risk map (buffers included) with the confidence map and the doubt
    ``P(level >= k)``; their coordinates are the input image's pixels (the maps have the image's size).
    """
    k = params.max_level  # argmax ignores the probabilities, its zones too
    doubt = result.tails[k] if result.tails is not None and k < len(result.tails) and not result.rule.is_argmax \
        else None
    zones = find_zones(result.risk, params, scale, confidence=result.confidence, doubt=doubt)
    return {"landing_zones": [z.to_dict() for z in zones],
            "landing_zone_search": search_info(params, result.risk.shape, scale)}


def _write(path: Path, data: bytes) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def summary(result: RiskResult, segmenter: Segmenter, table: RiskTable, source: str) -> dict:
    card = segmenter.card
    return {
        "source": source,
        "size": {"width": int(result.class_ids.shape[1]), "height": int(result.class_ids.shape[0])},
        "model": {"name": card.name, "version": card.version, "sha256": card.sha256, "backend": segmenter.backend.name,
                  "size_policy": segmenter.policy},
        "risk_table": {"name": table.name, "version": table.version},
        "scale": result.plan.to_dict() if result.plan else None,
        "domain": result.domain.to_dict() if result.domain else None,
        "buffers": result.buffers,
        "class_shares": dict(zip(CLASS_NAMES, class_shares(result.class_ids), strict=True)),
        "decision_rule": result.rule.to_dict(),
        "level_shares": {str(lv.level): s for lv, s in zip(LEVELS, level_shares(result.risk), strict=True)},
        "uncertain_share": uncertain_share(result.risk),
        "argmax_level_shares": {str(lv.level): s for lv, s in zip(LEVELS, result.argmax_level_shares, strict=True)}
        if result.argmax_level_shares is not None else None,
        "max_level": int(result.risk[result.risk < len(LEVELS)].max(initial=0)),
        "mean_confidence": float(result.confidence.mean()),
        "timings_ms": {k: round(v, 1) for k, v in result.timings_ms.items()},
    }


def _overlay(image: np.ndarray, risk_rgb: np.ndarray, alpha: float, info: dict) -> np.ndarray:
    out = overlay(image, risk_rgb, alpha)
    return draw_zones(out, info["landing_zones"]) if info.get("landing_zones") else out


def write_outputs(image: np.ndarray, result: RiskResult, out_dir: Path, stem: str, info: dict,
                  alpha: float = 0.5) -> dict:
    """Write every output file for one image; returns ``info`` with the file names added."""
    risk_rgb = colorize_levels(result.risk)
    files = {
        "class": (f"{stem}.class.png", encode_png(result.class_ids)),
        "class_color": (f"{stem}.class.color.png", encode_png(colorize_classes(result.class_ids))),
        "risk": (f"{stem}.risk.png", encode_png(result.risk)),
        "risk_color": (f"{stem}.risk.color.png", encode_png(risk_rgb)),
        "overlay": (f"{stem}.overlay.jpg", encode_jpeg(_overlay(image, risk_rgb, alpha, info))),
        "confidence": (f"{stem}.confidence.png", encode_png(quantize_confidence(result.confidence))),
        "confidence_color": (f"{stem}.confidence.color.png", encode_png(confidence_heatmap(result.confidence))),
    }
    for name, data in files.values():
        _write(out_dir / name, data)
    info = {**info, "files": {k: v[0] for k, v in files.items()}}
    _write(out_dir / f"{stem}.json", (json.dumps(info, indent=1) + "\n").encode())
    return info
