"""Landing zones of a stored prediction: from its class mask + confidence PNGs and a risk table version
(no re-inference), with the ground scale from the flight's altitude/camera fields and the media's EXIF.

Buffers in a request are in the unit of its radius: metres when ``radius_m`` is given (and a scale is
known), pixels otherwise; a level without a buffer gets none unless no buffer at all is given, in which
case the engine's default multiples of the radius apply (``app.risk.zone_params.DEFAULT_BUFFER_FACTORS``).
The map searched is the risk layer's (:func:`app.maps.layers.layer_key` at full size: the same class map, rule and
buffers); results are cached in memory by content (that key, the parameters, the scale).
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from dataclasses import replace

import cv2

from app.errors import Conflict, Invalid
from app.maps import drawn
from app.maps.images import read_png
from app.maps.layers import LayerKey, decode_probs, layer_key, record_ids
from app.maps.records import StoredLabel, StoredMedia
from app.risk.buffers import DEFAULT as DEFAULT_BUFFERS
from app.risk.buffers import SafetyBuffers
from app.risk.decision import DecisionRule, default_rule, tail_probabilities
from app.risk.scale import GroundScale
from app.risk.tables import RiskTable
from app.risk.zone_params import ZoneParams
from app.risk.zones import find_zones, no_zone_reason, search_info
from app.storage import Storage
from app.vocabulary import JobStatus

DEFAULT_RADIUS_PX = 16.0
DEFAULT_RADIUS_M = 2.5


def make_params(max_level: int = 2, radius_px: float | None = None, radius_m: float | None = None,
                buffers: dict[int, float | None] | None = None, top_n: int = 5,
                scale: GroundScale | None = None) -> ZoneParams:
    """ZoneParams from request values; Invalid (422) with the engine's message when they do not fit.

    Without any radius: ``DEFAULT_RADIUS_M`` when a scale is known, else ``DEFAULT_RADIUS_PX``.
    ``radius_m`` without a scale is refused unless ``radius_px`` is given as a fallback.
    """
    given = {lv: b for lv, b in (buffers or {}).items() if b is not None}
    if radius_px is None and radius_m is None:
        if scale is not None:
            radius_m = DEFAULT_RADIUS_M
        else:
            radius_px = DEFAULT_RADIUS_PX
    if radius_m is not None and scale is None and radius_px is None:
        raise Invalid("radius_m needs a ground scale: enter the flight's altitude above ground, sensor width and "
                      "focal length (or upload images with EXIF focal length), or give radius_px")
    metric = radius_m is not None and scale is not None
    try:
        return ZoneParams(max_level=max_level, radius_px=radius_px, radius_m=radius_m, top_n=top_n,
                          buffers_m=given if metric and given else None,
                          buffers_px=given if not metric and given else None)
    except ValueError as exc:
        raise Invalid(str(exc)) from exc


_CACHE: OrderedDict[tuple, tuple[tuple[dict, ...], dict]] = OrderedDict()
_CACHE_SIZE = 64
_LOCK = threading.Lock()


def _cached(storage: Storage, key: LayerKey, params: ZoneParams, scale: GroundScale | None
            ) -> tuple[tuple[dict, ...], dict]:
    cache_key = (str(storage.root), key, repr(params), scale)
    with _LOCK:
        if cache_key in _CACHE:
            _CACHE.move_to_end(cache_key)
            return _CACHE[cache_key]
    value = _compute(storage, key, params, scale)
    with _LOCK:
        _CACHE[cache_key] = value
        while len(_CACHE) > _CACHE_SIZE:
            _CACHE.popitem(last=False)
    return value


def _compute(storage: Storage, key: LayerKey, params: ZoneParams, scale: GroundScale | None
             ) -> tuple[tuple[dict, ...], dict]:
    """Zones on the drawn map of ``key`` (full resolution: the radii apply as they are); the doubt map is the
    stored probabilities' ``P(level >= k)``; a label fixes the pixels it changed (``key.partial``), every pixel
    when certified (no rule)."""
    ids, fixed = record_ids(storage, key)
    conf = read_png(storage, "confidence", key.confidence_sha)
    probs = decode_probs(storage.read("probs", key.probs_sha)) if key.probs_sha and not key.rule.is_argmax else None
    risk = drawn.levels(ids, probs, key.table, key.rule, dict(key.buffers), fixed)
    k = params.max_level
    tails = tail_probabilities(probs, key.table) if probs is not None else None  # argmax: no doubt
    doubt = tails[k] if tails is not None and k < len(tails) else None
    if doubt is not None and fixed is not None and fixed.any():  # the reviewed pixels are not in doubt
        doubt = cv2.resize(doubt, (ids.shape[1], ids.shape[0]), interpolation=cv2.INTER_LINEAR)
        doubt[fixed] = 0.0
    zones = find_zones(risk, params, scale, confidence=conf, doubt=doubt)
    info = search_info(params, risk.shape, scale)
    if not zones and params.top_n:
        info["no_zone_reason"] = no_zone_reason(risk, params, scale, doubt)
    return tuple(z.to_dict() for z in zones), info


def media_zones(storage: Storage, media: StoredMedia, table: RiskTable, params: ZoneParams,
                scale: GroundScale | None, rule: DecisionRule | None = None,
                buffers: SafetyBuffers = DEFAULT_BUFFERS, label: StoredLabel | None = None) -> dict:
    """``{"media_id", "table", "rule", "buffers", "landing_zones", "landing_zone_search", "scale"}`` of the
    latest prediction, searched on its risk map under ``rule`` (default: the shipped conservative rule; argmax
    for predictions that stored no probabilities) grown by the safety ``buffers``; on the map of record
    ``label`` (an accepted correction, filled in by the prediction where it left pixels unlabelled) when given."""
    pred = media.predictions[-1] if media.predictions else None
    if pred is None or pred.status != JobStatus.DONE or not pred.mask_sha256:
        raise Conflict(f"media {media.id} has no finished prediction ({pred.status if pred else 'none'})")
    mpp = scale.metres_per_pixel if scale else None
    key = replace(layer_key(media, pred, table, "risk-data", None, rule if rule is not None else default_rule(),
                            buffers, label), buffers=tuple(sorted(buffers.radii_px(mpp).items())))  # at ``scale``
    try:
        zones, info = _cached(storage, key, params, scale)
    except ValueError as exc:
        raise Invalid(str(exc)) from exc
    return {"media_id": media.id, "prediction_id": pred.id,
            "table": {"id": table.id, "name": table.name, "version": table.version}, "rule": key.rule.to_dict(),
            "buffers": buffers.to_dict(mpp),
            "width": media.width, "height": media.height,
            "landing_zones": [dict(z) for z in zones], "landing_zone_search": info,
            "scale": None if scale is None else scale.to_dict()}
