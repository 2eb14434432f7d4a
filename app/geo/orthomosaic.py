"""``groundrisk predict ORTHO.tif``: the model over a georeferenced orthomosaic, window by window.

The raster is read in core windows of ``window`` px, each grown by a context ``margin`` (at least the largest
safety buffer plus :data:`MIN_MARGIN_PX`); every read window goes through :func:`app.prediction.assess` at the
transform's GSD (the segmenter's scale-aware plan: scaled to training scale, overlapping tiles with blended
logits inside the window), and only its core is written. Pixels outside the orthomosaic (its mask: alpha band
or nodata) are unknown (255) and never landed on. Outputs, with the input's CRS, transform and size:

- ``NAME.class.tif`` (SDD ids), ``NAME.risk.tif`` (levels under the decision rule and buffers, with the risk
  palette), ``NAME.confidence.tif`` (0..255 = softmax 0..1): Cloud-Optimized GeoTIFFs;
- ``NAME.geojson``: the footprint (EPSG:4326) with level shares and the expected people on the seen ground
  (:func:`app.risk.density.expected_people` window by window), and the best landing zones as points;
- ``NAME.json``: provenance, scale, shares, timings, zones in pixels and degrees.

Memory holds one read window's image, maps and logits at a time (and GDAL's capped block cache), whatever the
raster's size.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import rasterio

from app.geo.features import collection, footprint_feature, geojson_bytes, zone_feature
from app.geo.raster import CogWriter, RasterError, gdal_env, georeference_of, windows
from app.ml.segmenter import Segmenter
from app.prediction import _write, assess, landing_zones
from app.risk.buffers import SafetyBuffers
from app.risk.decision import UNCERTAIN_BASE, DecisionRule
from app.risk.density import WARNING as DENSITY_WARNING
from app.risk.density import expected_people
from app.risk.render import quantize_confidence
from app.risk.scale import GroundScale
from app.risk.tables import RiskTable
from app.risk.taxonomy import CLASS_NAMES, IGNORE_INDEX, LEVELS, NUM_LEVELS, PERSON_CLASS_ID, level_palette
from app.risk.zone_params import ZoneParams

DEFAULT_WINDOW_PX = 2048
MIN_MARGIN_PX = 128


def _palette() -> dict[int, tuple[int, int, int]]:
    """The risk COG's colour table: levels in their colours, uncertain values in their level's, unknown white."""
    pal = level_palette()
    colours = {v: tuple(int(c) for c in pal[v]) for v in range(256)}
    for lv in range(1, NUM_LEVELS):
        colours[UNCERTAIN_BASE + lv] = colours[lv]
    return colours


def _rgb(src, window) -> tuple[np.ndarray, np.ndarray]:
    """(H, W, 3) uint8 RGB of a window and its validity mask (True: inside the orthomosaic)."""
    if src.dtypes[0] != "uint8":
        raise RasterError(f"{src.name}: {src.dtypes[0]} samples; an 8-bit RGB orthomosaic is expected")
    bands = (1, 2, 3) if src.count >= 3 else (1, 1, 1)
    rgb = np.ascontiguousarray(src.read(bands, window=window).transpose(1, 2, 0))
    return rgb, src.dataset_mask(window=window) > 0


def _core_people(probs: np.ndarray, valid: np.ndarray, ys: slice, xs: slice, gsd_m: float) -> np.ndarray:
    """(expected, low, high) people on a window's core (seen ground only) from its P(person) cells."""
    ph, pw = probs.shape[1:]
    h, w = valid.shape
    r0, r1, c0, c1 = (round(ys.start * ph / h), round(ys.stop * ph / h), round(xs.start * pw / w),
                      round(xs.stop * pw / w))
    seen = cv2.resize(valid.astype(np.float32), (pw, ph), interpolation=cv2.INTER_AREA)
    core = (probs[PERSON_CLASS_ID] * seen)[r0:r1, c0:c1]
    got = expected_people(core, (ys.stop - ys.start, xs.stop - xs.start), gsd_m)
    return np.array([got.expected, got.low, got.high])


def _separated(zones: list[dict], top_n: int) -> list[dict]:
    """The best ``top_n`` zones (lowest score) whose centres are at least two radii apart."""
    picked: list[dict] = []
    for z in sorted(zones, key=lambda z: z["score"]):
        if all(math.hypot(z["x"] - p["x"], z["y"] - p["y"]) >= z["radius_px"] + p["radius_px"] for p in picked):
            picked.append(z)
        if len(picked) == top_n:
            break
    return picked


def predict_orthomosaic(path: Path, out_dir: Path, stem: str, segmenter: Segmenter, table: RiskTable,
                        rule: DecisionRule, buffers: SafetyBuffers, zone_params: ZoneParams,
                        window: int = DEFAULT_WINDOW_PX,
                        on_window: Callable[[int, int], None] | None = None) -> dict:
    """Run the orthomosaic at ``path``; write the outputs named in the module docstring; return the summary."""
    t0 = time.perf_counter()
    with gdal_env(), rasterio.open(path) as src:
        geo = georeference_of(src)
        scale = GroundScale(geo.gsd_m, "geotransform")
        margin = MIN_MARGIN_PX + math.ceil(max(buffers.radii_px(geo.gsd_m).values(), default=0.0))
        names = {k: out_dir / f"{stem}.{k}.tif" for k in ("class", "risk", "confidence")}
        writers = {"class": CogWriter(names["class"], geo, IGNORE_INDEX, description="SDD class id"),
                   "risk": CogWriter(names["risk"], geo, IGNORE_INDEX, _palette(), "risk level"),
                   "confidence": CogWriter(names["confidence"], geo, description="confidence x 255")}
        counts = np.zeros(256, np.int64)
        class_counts = np.zeros(256, np.int64)
        zones: list[dict] = []
        people = np.zeros(3)
        timings = {"inference": 0.0, "postprocess": 0.0, "risk": 0.0}
        plan = None
        try:
            pairs = list(windows(geo.width, geo.height, window, margin))
            for n, (core, read) in enumerate(pairs, 1):
                rgb, valid = _rgb(src, read)
                ys = slice(core.row_off - read.row_off, core.row_off - read.row_off + core.height)
                xs = slice(core.col_off - read.col_off, core.col_off - read.col_off + core.width)
                if not valid.any():
                    empty = np.full((core.height, core.width), IGNORE_INDEX, np.uint8)
                    writers["class"].write(core, empty)
                    writers["risk"].write(core, empty)
                    writers["confidence"].write(core, np.zeros_like(empty))
                else:
                    result = assess(rgb, segmenter, table, scale, rule, buffers)
                    plan = plan or result.plan
                    for k, v in result.timings_ms.items():
                        timings[k] = timings.get(k, 0.0) + v
                    result.risk[~valid] = IGNORE_INDEX
                    result.class_ids[~valid] = IGNORE_INDEX
                    result.confidence[~valid] = 0.0
                    found = landing_zones(result, zone_params, scale)["landing_zones"]
                    zones += [z | {"x": z["x"] + read.col_off, "y": z["y"] + read.row_off} for z in found
                              if ys.start <= z["y"] < ys.stop and xs.start <= z["x"] < xs.stop]
                    risk, ids = result.risk[ys, xs], result.class_ids[ys, xs]
                    if result.probs is not None:
                        people += _core_people(result.probs, valid, ys, xs, geo.gsd_m)
                    counts += np.bincount(risk.ravel(), minlength=256)
                    class_counts += np.bincount(ids.ravel(), minlength=256)
                    writers["class"].write(core, ids)
                    writers["risk"].write(core, risk)
                    writers["confidence"].write(core, quantize_confidence(result.confidence[ys, xs]))
                    del result
                if on_window:
                    on_window(n, len(pairs))
            t1 = time.perf_counter()
            for w in writers.values():
                w.finish()
        except BaseException:
            for w in writers.values():
                w.abort()
            raise
    timings["cog"] = (time.perf_counter() - t1) * 1e3
    timings["total"] = (time.perf_counter() - t0) * 1e3
    seen = int(counts.sum() - counts[IGNORE_INDEX])
    shares = {str(lv.level): (float(counts[lv.level] / seen) if seen else 0.0) for lv in LEVELS}
    present = [lv.level for lv in LEVELS if counts[lv.level] or counts[UNCERTAIN_BASE + lv.level]]
    best = _separated(zones, zone_params.top_n)
    lons, lats = geo.pixel_to_wgs84([z["x"] + 0.5 for z in best], [z["y"] + 0.5 for z in best])
    for z, lon, lat in zip(best, lons, lats):
        z["lon"], z["lat"] = round(float(lon), 8), round(float(lat), 8)
    info = {
        "source": str(path), "kind": "orthomosaic", "size": {"width": geo.width, "height": geo.height},
        "georeference": geo.to_dict(), "window_px": window, "margin_px": margin, "windows": len(pairs),
        "model": {"name": segmenter.card.name, "version": segmenter.card.version, "sha256": segmenter.card.sha256,
                  "backend": segmenter.backend.name, "size_policy": segmenter.policy},
        "risk_table": {"name": table.name, "version": table.version}, "decision_rule": rule.to_dict(),
        "scale": plan.to_dict() if plan else None, "buffers": buffers.to_dict(geo.gsd_m),
        "seen_share": seen / (geo.width * geo.height),
        "level_shares": shares, "max_level": max(present) if present else None,
        "class_shares": {name: float(class_counts[i] / seen) if seen else 0.0 for i, name in enumerate(CLASS_NAMES)},
        "expected_people": _people_summary(people, seen * geo.gsd_m ** 2 / 1e6),
        "landing_zones": best, "timings_ms": {k: round(v, 1) for k, v in timings.items()},
        "files": {k: p.name for k, p in names.items()} | {"geojson": f"{stem}.geojson", "json": f"{stem}.json"},
    }
    props = {"name": stem, "max_level": info["max_level"], "level_shares": shares, "gsd_cm": round(geo.gsd_m * 100, 4),
             "crs": geo.crs, "source": path.name, "expected_people": info["expected_people"]}
    fc = collection(stem, [footprint_feature(geo.footprint, props)] +
                    [zone_feature(z["lon"], z["lat"], z, i) for i, z in enumerate(best, 1)],
                    {"model": info["model"]["name"], "risk_table": info["risk_table"]})
    _write(out_dir / f"{stem}.geojson", geojson_bytes(fc))
    _write(out_dir / f"{stem}.json", (json.dumps(info, indent=1) + "\n").encode())
    return info


def _people_summary(people: np.ndarray, seen_km2: float) -> dict:
    expected, low, high = (round(float(v), 2) for v in people)
    return {"expected": expected, "low": low, "high": high, "seen_km2": seen_km2,
            "density_per_km2": expected / seen_km2 if seen_km2 else None, "note": DENSITY_WARNING}
