"""The evidence report's images, as data: URIs the HTML and the PDF carry: an image's risk overlay with its
landing zones (:func:`overlay_uri`, JPEG), an orthomosaic's risk overview (:func:`ortho_overview_uri`, PNG: its
run's risk over its image, read from the COGs' overviews), and a video's key frames (:func:`key_frames`, issue
38, JPEG): a few sampled frames of its analysis run, picked for what they show (:func:`pick`: the first, the
first at the run's highest risk level, the one with the most people, the last), each with its risk layer over it
and, where the run remembered risk, its remembered risk over it."""

from __future__ import annotations

import base64

import cv2
import numpy as np
import rasterio.errors

from app import models
from app.maps import images, layers
from app.ml.processing import fit_longest
from app.risk import render
from app.risk.buffers import SafetyBuffers
from app.risk.decision import DecisionRule
from app.risk.tables import RiskTable
from app.services import orthomosaics
from app.services.errors import ServiceError

OVERLAY_SIDE = 640
"""The longest side of an image's overlay in the report."""
KEY_FRAME_SIDE = 480
"""The longest side of a key frame's images."""


def _downscaled(rgb: np.ndarray, side: int) -> np.ndarray:
    """``rgb`` with its longest side brought down to ``side`` px (area-averaged; kept when shorter)."""
    size = fit_longest(rgb.shape[1], rgb.shape[0], side)
    return rgb if size == (rgb.shape[1], rgb.shape[0]) else cv2.resize(rgb, size, interpolation=cv2.INTER_AREA)


def _jpeg_uri(rgb: np.ndarray, side: int) -> str:
    jpeg = render.encode_jpeg(_downscaled(rgb, side), 82)
    return "data:image/jpeg;base64," + base64.b64encode(jpeg).decode("ascii")


def _overlay_rgb(storage, m: models.Media, pred: models.Prediction, table: RiskTable, rule: DecisionRule,
                 buffers: SafetyBuffers, record: models.Label | None) -> np.ndarray:
    key = layers.layer_key(m, pred, table, "overlay", min(1024, max(m.width, m.height)), rule,
                           buffers, record)
    return cv2.cvtColor(cv2.imdecode(np.frombuffer(layers.render_png(storage, key), np.uint8), cv2.IMREAD_COLOR),
                        cv2.COLOR_BGR2RGB)


def overlay_uri(storage, m: models.Media, pred: models.Prediction, table: RiskTable, zone_list: list[dict],
                rule: DecisionRule, buffers: SafetyBuffers, record: models.Label | None) -> str | None:
    """The risk overlay, downscaled to OVERLAY_SIDE px, with the zones drawn (None: its maps are unreadable)."""
    try:
        rgb = _overlay_rgb(storage, m, pred, table, rule, buffers, record)
    except (OSError, ValueError, KeyError, cv2.error):
        return None
    rgb = _downscaled(rgb, OVERLAY_SIDE)
    return _jpeg_uri(render.draw_zones(rgb, zone_list, scale=rgb.shape[1] / m.width), OVERLAY_SIDE)


def ortho_overview_uri(storage, m: models.Media) -> str | None:
    """Orthomosaic ``m``'s latest finished run as its flight map's hover shows it, at OVERLAY_SIDE px: the risk
    COG's overview, the worst level of each block, over the image's overview
    (:func:`app.services.orthomosaics.overview_png`; never the whole raster), as a PNG data: URI (transparent
    outside the mosaic); None when it cannot be read."""
    try:
        png, _ = orthomosaics.overview_png(storage, m, "overlay", OVERLAY_SIDE)
    except (OSError, ValueError, rasterio.errors.RasterioError, ServiceError):
        return None
    return "data:image/png;base64," + base64.b64encode(png).decode("ascii")


def pick(rows: list[dict]) -> list[tuple[int, list[str]]]:
    """(index in ``rows``, why) of a run's key frames, in time order: the first sampled frame, the first at the
    run's highest max level, the one with the most people (where any were seen) and the last; a frame that is
    several of these is listed once with all its reasons. ``rows``: the report's frame rows (``max_level``,
    ``people``), in time order."""
    if not rows:
        return []
    why: dict[int, list[str]] = {0: ["first sampled frame"]}
    top = max(r["max_level"] for r in rows)
    why.setdefault(next(i for i, r in enumerate(rows) if r["max_level"] == top), []).append(
        f"first at the run's highest level, {top}")
    people = [r.get("people") or 0 for r in rows]
    if max(people) > 0:
        why.setdefault(people.index(max(people)), []).append(f"most people ({max(people)})")
    why.setdefault(len(rows) - 1, []).append("last sampled frame")
    return sorted(why.items())


def _remembered_rgb(storage, frame: models.Frame) -> np.ndarray:
    """The frame with its remembered-risk levels over it (the run's table and rule, colourised)."""
    rgb = images.media_rgb(storage, frame.media)
    remembered = images.read_png(storage, "mask", frame.remembered_sha256)
    remembered = cv2.resize(remembered, (rgb.shape[1], rgb.shape[0]), interpolation=cv2.INTER_NEAREST)
    return render.overlay(rgb, render.colorize_levels(remembered))


def key_frames(storage, frames: list[models.Frame], rows: list[dict], table: RiskTable, rule: DecisionRule,
               buffers: SafetyBuffers) -> list[dict]:
    """The key frames (:func:`pick`) of a run's ``frames`` (``rows``: their report rows, the same order): time,
    index, max level, why, ``risk`` (the frame under its risk layer: ``table``, ``rule`` and ``buffers``, the
    model's map) and ``remembered`` (under the run's remembered risk; None without memory); an image whose maps
    cannot be read is None."""
    out = []
    for k, reasons in pick(rows):
        frame, row = frames[k], rows[k]
        item = {"position": frame.position, "index": frame.index, "t_s": frame.t_s, "media_id": frame.media_id,
                "max_level": row["max_level"], "remembered_max": row.get("remembered_max"), "why": reasons,
                "risk": None, "remembered": None}
        try:
            item["risk"] = _jpeg_uri(_overlay_rgb(storage, frame.media, frame.frame_prediction, table, rule, buffers,
                                                  None), KEY_FRAME_SIDE)
        except (OSError, ValueError, KeyError, cv2.error):
            pass
        if frame.remembered_sha256:
            try:
                item["remembered"] = _jpeg_uri(_remembered_rgb(storage, frame), KEY_FRAME_SIDE)
            except (OSError, ValueError, KeyError, cv2.error):
                pass
        out.append(item)
    return out
