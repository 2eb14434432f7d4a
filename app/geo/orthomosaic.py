"""``groundrisk predict ORTHO.tif``: the model over a georeferenced orthomosaic, window by window.

The raster is read in core windows of ``window`` px, each grown by a context ``margin`` (at least the largest
safety buffer plus :data:`MIN_MARGIN_PX`); every read window goes through :func:`app.prediction.assess` at the
transform's GSD (the segmenter's scale-aware plan: scaled to training scale, overlapping tiles with blended
logits inside the window), and only its core is written. Pixels outside the orthomosaic (its mask: alpha band
or nodata) are unknown (255) and never landed on. Outputs, with the input's CRS, transform and size:

- ``NAME.class.tif`` (SDD ids), ``NAME.risk.tif`` (levels under the decision rule and buffers, with the risk
  palette; its overviews hold the worst level of the cells they cover), ``NAME.confidence.tif`` (0..255 =
  softmax 0..1): Cloud-Optimized GeoTIFFs;
- ``NAME.geojson``: the footprint (EPSG:4326) with level shares and the expected people on the seen ground
  (:func:`app.risk.density.expected_people` window by window), and the best landing zones as points;
- ``NAME.json``: provenance, scale, shares, timings, zones in pixels and degrees, and ``people_grid``
  (:func:`people_grid`): the expected person area and the seen pixels of each block of :func:`block_px` raster
  pixels, so that the people of any part of the mosaic (an operational volume) can be counted from them.

Each window is :func:`assess_window`, computed by a :data:`WindowRunner`: one after another in this process
(:func:`local_windows`), or on Celery workers from the run's :func:`recipe` (``GROUNDRISK_QUEUE=celery``:
app/jobs/orthomosaic_tasks.py); :func:`predict_orthomosaic` writes the windows into the COGs as they come and adds
their figures up in window order, so both give the same outputs.

Memory holds one read window's image, maps and logits at a time (and GDAL's capped block cache), whatever the
raster's size.
"""

from __future__ import annotations

import json
import math
import time
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, fields
from pathlib import Path

import cv2
import numpy as np
import rasterio
from rasterio.enums import MaskFlags
from rasterio.windows import Window

from app.geo.features import collection, footprint_feature, geojson_bytes, object_features, zone_feature
from app.geo.mosaic import risk_colormap
from app.geo.objects import NOT_ASSESSABLE, probable_objects
from app.geo.raster import CogWriter, RasterError, gdal_env, georeference_of, read_georeference, windows
from app.ml.scale_policy import Budget
from app.ml.segmenter import Segmenter
from app.prediction import RiskResult, _write, landing_zones, plan_for
from app.risk.buffers import SafetyBuffers
from app.risk.decision import UNCERTAIN_BASE, DecisionRule, parse_rule, tail_probabilities
from app.risk.density import FOOTPRINT_RANGE_M2, PERSON_FOOTPRINT_M2, expected_people
from app.risk.density import WARNING as DENSITY_WARNING
from app.risk.maps import buffer_levels, drawn_levels
from app.risk.render import quantize_confidence
from app.risk.scale import GroundScale
from app.risk.severity import SEVERITY
from app.risk.tables import RiskTable, parse_table
from app.risk.taxonomy import CLASS_NAMES, IGNORE_INDEX, LEVELS, PERSON_CLASS_ID
from app.risk.zone_params import ZoneParams

DEFAULT_WINDOW_PX = 2048
MIN_MARGIN_PX = 128
BLOCK_PX = 512
"""The side of a block of the people grid (raster pixels), doubled by :func:`block_px` for a large raster."""
MAX_BLOCKS = 1024
"""The most blocks a people grid has (about 20 bytes of JSON each)."""


def block_px(width: int, height: int) -> int:
    """The people grid's block side for a ``width`` x ``height`` raster: :data:`BLOCK_PX`, doubled until the grid
    has at most :data:`MAX_BLOCKS` blocks (512 px up to 2^28 px: 96 blocks at 24 Mpx)."""
    size = BLOCK_PX
    while math.ceil(width / size) * math.ceil(height / size) > MAX_BLOCKS:
        size *= 2
    return size


def _rgb(src, window) -> tuple[np.ndarray, np.ndarray | None]:
    """(H, W, 3) uint8 RGB of a window (GDAL writes the pixels straight into that array: no band-first copy to
    transpose) and its validity mask (True: inside the orthomosaic; None where every pixel is, a raster without
    alpha, mask or nodata)."""
    if src.dtypes[0] != "uint8":
        raise RasterError(f"{src.name}: {src.dtypes[0]} samples; an 8-bit RGB orthomosaic is expected")
    bands = (1, 2, 3) if src.count >= 3 else (1, 1, 1)
    rgb = np.empty((window.height, window.width, 3), np.uint8)
    src.read(bands, window=window, out=rgb.transpose(2, 0, 1))
    if all(flags == [MaskFlags.all_valid] for flags in src.mask_flag_enums):
        return rgb, None
    return rgb, src.dataset_mask(window=window) > 0


def _seen(valid: np.ndarray | None, shape: tuple[int, int], cells: tuple[int, int]) -> np.ndarray:
    """(h, w) float32: the share of each of the ``cells`` (the probabilities' grid) inside the orthomosaic, from the
    (H, W) ``valid`` mask (None: all of it, averaged from a mask of ones: the float bits of an all-True mask)."""
    mask = np.ones(shape, np.float32) if valid is None else valid.astype(np.float32)
    return cv2.resize(mask, (cells[1], cells[0]), interpolation=cv2.INTER_AREA)


def _core_people(probs: np.ndarray, seen: np.ndarray, shape: tuple[int, int], ys: slice, xs: slice,
                 gsd_m: float) -> np.ndarray:
    """(expected, low, high) people on a window's core (seen ground only) from its P(person) cells; ``shape``: the
    read window's (H, W)."""
    ph, pw = probs.shape[1:]
    h, w = shape
    r0, r1, c0, c1 = (round(ys.start * ph / h), round(ys.stop * ph / h), round(xs.start * pw / w),
                      round(xs.stop * pw / w))
    core = (probs[PERSON_CLASS_ID] * seen)[r0:r1, c0:c1]
    got = expected_people(core, (ys.stop - ys.start, xs.stop - xs.start), gsd_m)
    return np.array([got.expected, got.low, got.high])


def _edges(start: int, stop: int, offset: int, size: int) -> list[int]:
    """The edges of the blocks of ``size`` px that the core pixels ``start..stop`` (in the read window, which starts
    at raster pixel ``offset``) meet, in read-window pixels: ``start``, each block edge inside, ``stop``."""
    first = (start + offset) // size + 1
    return [start] + [e * size - offset for e in range(first, math.ceil((stop + offset) / size))] + [stop]


def _core_blocks(probs: np.ndarray | None, seen: np.ndarray | None, risk_core: np.ndarray, shape: tuple[int, int],
                 core: Window, read: Window, gsd_m: float, size: int) -> np.ndarray:
    """(2, rows, cols) float64 over the blocks of ``size`` px the core meets (the first at raster block
    ``(core.row_off // size, core.col_off // size)``): each block's part of :func:`_core_people`'s expected person
    area (m², ``sum P(person) x cell area`` on the same cells, a block edge taken to the nearest cell edge as the
    core's are) and its seen pixels (``risk_core`` not 255). The blocks of a core add up to its person area."""
    ys = _edges(core.row_off - read.row_off, core.row_off - read.row_off + core.height, read.row_off, size)
    xs = _edges(core.col_off - read.col_off, core.col_off - read.col_off + core.width, read.col_off, size)
    out = np.zeros((2, len(ys) - 1, len(xs) - 1))
    known = risk_core != IGNORE_INDEX
    for i in range(len(ys) - 1):
        for j in range(len(xs) - 1):
            out[1, i, j] = np.count_nonzero(known[ys[i] - ys[0]:ys[i + 1] - ys[0], xs[j] - xs[0]:xs[j + 1] - xs[0]])
    if probs is None:
        return out
    ph, pw = probs.shape[1:]
    h, w = shape
    rows, cols = [round(y * ph / h) for y in ys], [round(x * pw / w) for x in xs]
    cells = (rows[-1] - rows[0]) * (cols[-1] - cols[0])
    if not cells:
        return out
    cell_m2 = core.height * core.width / cells * gsd_m ** 2  # as expected_people takes it on the core
    person = probs[PERSON_CLASS_ID] * seen
    for i in range(len(rows) - 1):
        for j in range(len(cols) - 1):
            part = np.asarray(person[rows[i]:rows[i + 1], cols[j]:cols[j + 1]], np.float64)
            out[0, i, j] = float(part.sum()) * cell_m2
    return out


def _core_objects(result: RiskResult, levels: np.ndarray, seen: np.ndarray | None, table: RiskTable, gsd_m: float,
                  core: Window, read: Window) -> list[dict]:
    """The probable objects of a read window whose centroid lies in its core, in raster pixels (each object is
    found whole in the window that holds its centroid, so none is counted twice). ``levels``: the window's levels
    under the rule before the buffers, which :func:`app.geo.objects.assessed_objects` would draw again; the rest
    is its call."""
    person = None if result.probs is None else result.probs[PERSON_CLASS_ID] * seen
    in_domain = result.domain.in_domain if result.domain else None
    found = probable_objects(result.class_ids, levels, table.levels, gsd_m, result.probs, person,
                             NOT_ASSESSABLE if in_domain is False else None)
    x0, y0 = core.col_off - read.col_off, core.row_off - read.row_off
    return [o | {"x": round(o["x"] + read.col_off, 2), "y": round(o["y"] + read.row_off, 2)} for o in found
            if x0 <= o["x"] < x0 + core.width and y0 <= o["y"] < y0 + core.height]


def _separated(zones: list[dict], top_n: int) -> list[dict]:
    """The best ``top_n`` zones (lowest score) whose centres are at least two radii apart."""
    picked: list[dict] = []
    for z in sorted(zones, key=lambda z: z["score"]):
        if all(math.hypot(z["x"] - p["x"], z["y"] - p["y"]) >= z["radius_px"] + p["radius_px"] for p in picked):
            picked.append(z)
        if len(picked) == top_n:
            break
    return picked


@dataclass
class WindowResult:
    """What one read window gives its core: the class ids, risk levels and quantized confidence of the core, its
    level and class counts, landing zones (raster pixels), expected people (expected, low, high), timings and
    scale plan (None for a window outside the orthomosaic); ``worker``: who computed it (a fan-out's worker);
    ``blocks``: its part of the people grid (:func:`_core_blocks`: person area and seen pixels of the blocks its
    core meets, the first at block ``block_at`` (row, col))."""

    n: int
    ids: np.ndarray
    risk: np.ndarray
    confidence: np.ndarray
    counts: np.ndarray
    class_counts: np.ndarray
    people: np.ndarray
    zones: list[dict]
    timings: dict
    plan: dict | None
    worker: str = ""
    objects: list[dict] = field(default_factory=list)
    blocks: np.ndarray = field(default_factory=lambda: np.zeros((2, 0, 0)))
    block_at: tuple[int, int] = (0, 0)

    def save(self, path: Path) -> None:
        """Write it to ``path`` (``.npz``) atomically."""
        meta = {"n": self.n, "zones": self.zones, "timings": self.timings, "plan": self.plan, "worker": self.worker,
                "objects": self.objects, "block_at": list(self.block_at)}
        tmp = path.with_name(path.name + ".part.npz")
        np.savez_compressed(tmp, ids=self.ids, risk=self.risk, confidence=self.confidence, counts=self.counts,
                            class_counts=self.class_counts, people=self.people, blocks=self.blocks,
                            meta=np.array(json.dumps(meta)))
        tmp.replace(path)

    @classmethod
    def load(cls, path: Path) -> WindowResult:
        with np.load(path) as z:
            meta = json.loads(str(z["meta"]))
            return cls(meta["n"], z["ids"], z["risk"], z["confidence"], z["counts"], z["class_counts"], z["people"],
                       meta["zones"], meta["timings"], meta["plan"], meta["worker"], meta["objects"], z["blocks"],
                       tuple(meta["block_at"]))


def margin_px(buffers: SafetyBuffers, gsd_m: float) -> int:
    """The context every core window is read with: :data:`MIN_MARGIN_PX` plus the largest safety buffer."""
    return MIN_MARGIN_PX + math.ceil(max(buffers.radii_px(gsd_m).values(), default=0.0))


def _assess(rgb: np.ndarray, segmenter: Segmenter, table: RiskTable, scale: GroundScale, rule: DecisionRule,
            buffers: SafetyBuffers) -> tuple[RiskResult, np.ndarray]:
    """:func:`app.prediction.assess` of one read window (the same class ids, confidence, tails and risk levels)
    and its levels under the rule before the buffers, which the probable objects are found on; without the argmax
    level shares (no window reports them)."""
    seg = segmenter.predict(rgb, plan_for(segmenter, rgb.shape[1], rgb.shape[0], scale))
    t0 = time.perf_counter()
    tails = tail_probabilities(seg.probs, table)
    ruled = drawn_levels(seg.class_ids, table, tails, rule)
    radii = buffers.radii_px(scale.metres_per_pixel)
    risk = buffer_levels(ruled, radii) if radii else ruled
    timings = {**seg.timings_ms, "risk": (time.perf_counter() - t0) * 1e3}
    return RiskResult(seg.class_ids, seg.confidence, risk, timings, seg.plan, rule, None, seg.domain,
                      buffers.to_dict(scale.metres_per_pixel), seg.probs, tails), ruled


def assess_window(src, n: int, core: Window, read: Window, segmenter: Segmenter, table: RiskTable,
                  rule: DecisionRule, buffers: SafetyBuffers, zone_params: ZoneParams) -> WindowResult:
    """Window ``n`` of the open orthomosaic ``src``: ``read`` (the core and its context) through :func:`_assess`
    (:func:`app.prediction.assess`) at the transform's GSD, kept on ``core``."""
    gsd_m = georeference_of(src).gsd_m
    scale = GroundScale(gsd_m, "geotransform")
    rgb, valid = _rgb(src, read)
    ys = slice(core.row_off - read.row_off, core.row_off - read.row_off + core.height)
    xs = slice(core.col_off - read.col_off, core.col_off - read.col_off + core.width)
    none = np.zeros(256, np.int64)
    size = block_px(src.width, src.height)
    block_at = (core.row_off // size, core.col_off // size)
    if valid is not None and not valid.any():
        empty = np.full((core.height, core.width), IGNORE_INDEX, np.uint8)
        blocks = _core_blocks(None, None, empty, rgb.shape[:2], core, read, gsd_m, size)
        return WindowResult(n, empty, empty, np.zeros_like(empty), none, none, np.zeros(3), [], {}, None,
                            blocks=blocks, block_at=block_at)
    result, ruled = _assess(rgb, segmenter, table, scale, rule, buffers)
    if valid is not None:
        outside = ~valid
        for plane, value in ((result.risk, IGNORE_INDEX), (ruled, IGNORE_INDEX), (result.class_ids, IGNORE_INDEX),
                             (result.confidence, 0.0)):
            plane[outside] = value
    found = landing_zones(result, zone_params, scale)["landing_zones"]
    zones = [z | {"x": z["x"] + read.col_off, "y": z["y"] + read.row_off} for z in found
             if ys.start <= z["y"] < ys.stop and xs.start <= z["x"] < xs.stop]
    risk, ids = np.ascontiguousarray(result.risk[ys, xs]), np.ascontiguousarray(result.class_ids[ys, xs])
    seen = None if result.probs is None else _seen(valid, rgb.shape[:2], result.probs.shape[1:])
    people = np.zeros(3) if seen is None else _core_people(result.probs, seen, rgb.shape[:2], ys, xs, gsd_m)
    return WindowResult(n, ids, risk, quantize_confidence(result.confidence[ys, xs]),
                        np.bincount(risk.ravel(), minlength=256), np.bincount(ids.ravel(), minlength=256), people,
                        zones, dict(result.timings_ms), result.plan.to_dict(),
                        objects=_core_objects(result, ruled, seen, table, gsd_m, core, read),
                        blocks=_core_blocks(result.probs, seen, risk, rgb.shape[:2], core, read, gsd_m, size),
                        block_at=block_at)


WindowRunner = Callable[[Path, list[tuple[Window, Window]]], Iterator[WindowResult]]
"""``run(orthomosaic path, [(core, read) window pairs])``: every window's :class:`WindowResult`, in any order
(here one after another; with ``GROUNDRISK_QUEUE=celery`` on Celery workers: app/jobs/orthomosaic_tasks.py)."""


def local_windows(segmenter: Segmenter, table: RiskTable, rule: DecisionRule, buffers: SafetyBuffers,
                  zone_params: ZoneParams) -> WindowRunner:
    """The windows run one after another in this process."""

    def run(path: Path, pairs: list[tuple[Window, Window]]) -> Iterator[WindowResult]:
        with gdal_env(), rasterio.open(path) as src:
            for n, (core, read) in enumerate(pairs):
                yield assess_window(src, n, core, read, segmenter, table, rule, buffers, zone_params)

    return run


def recipe(path: Path, segmenter: Segmenter, table: RiskTable, rule: DecisionRule, buffers: SafetyBuffers,
           zone_params: ZoneParams) -> dict:
    """What another process needs to compute this run's windows as this one would, as JSON: the raster's path, the
    model file (with its sha256: a worker refuses another) and options, the table, rule, buffers and zone
    parameters (:func:`from_recipe`)."""
    zones = {f.name: getattr(zone_params, f.name) for f in fields(zone_params)}
    zones |= {"weights": zone_params.weights.to_dict()}
    return {"path": str(Path(path).resolve()),
            "model": {"path": str(Path(segmenter.model_path).resolve()), "sha256": segmenter.card.sha256,
                      "backend": segmenter.backend.name, "policy": segmenter.policy, "tile_scale": segmenter.tile_scale,
                      "overlap": segmenter.overlap, "max_tiles": segmenter.budget.max_tiles,
                      "max_upscale": segmenter.budget.max_upscale, "views": segmenter.views},
            "table": table.to_dict(), "rule": rule.to_dict(),
            "buffers": {"name": buffers.name, "metres": buffers.metres, "fallback_px": buffers.fallback_px},
            "zones": zones}


def from_recipe(data: dict, threads: int | None) -> tuple[Segmenter, RiskTable, DecisionRule, SafetyBuffers,
                                                          ZoneParams]:
    """The segmenter (on ``threads``), table, rule, buffers and zone parameters of a :func:`recipe`."""
    m = data["model"]
    segmenter = Segmenter.from_path(m["path"], threads=threads, backend=m["backend"], policy=m["policy"],
                                    tile_scale=m["tile_scale"], overlap=m["overlap"], views=m["views"],
                                    budget=Budget(max_tiles=m["max_tiles"], max_upscale=m["max_upscale"]))
    if segmenter.card.sha256 != m["sha256"]:
        raise RasterError(f"{m['path']}: this model is not the one the run asked for (sha256 {m['sha256'][:12]})")
    b = data["buffers"]
    buffers = SafetyBuffers(b["name"], {int(k): float(v) for k, v in b["metres"].items()},
                            {int(k): float(v) for k, v in b["fallback_px"].items()})
    return segmenter, parse_table(data["table"]), parse_rule(data["rule"]), buffers, ZoneParams(**data["zones"])


def predict_orthomosaic(path: Path, out_dir: Path, stem: str, segmenter: Segmenter, table: RiskTable,
                        rule: DecisionRule, buffers: SafetyBuffers, zone_params: ZoneParams,
                        window: int = DEFAULT_WINDOW_PX,
                        on_window: Callable[[int, int], None] | None = None,
                        run_windows: WindowRunner | None = None) -> dict:
    """Run the orthomosaic at ``path``; write the outputs named in the module docstring; return the summary.
    ``run_windows`` computes the windows (default: :func:`local_windows`, in this process); they are merged into
    the outputs as they come, in any order, and the summary adds them up in window order (the same figures,
    whoever computed them)."""
    t0 = time.perf_counter()
    run_windows = run_windows or local_windows(segmenter, table, rule, buffers, zone_params)
    geo = read_georeference(path)
    margin = margin_px(buffers, geo.gsd_m)
    pairs = list(windows(geo.width, geo.height, window, margin))
    names = {k: out_dir / f"{stem}.{k}.tif" for k in ("class", "risk", "confidence")}
    got: dict[int, WindowResult] = {}  # each window's figures, without its maps
    with gdal_env():
        writers = {"class": CogWriter(names["class"], geo, IGNORE_INDEX, description="SDD class id"),
                   "risk": CogWriter(names["risk"], geo, IGNORE_INDEX, risk_colormap(), "risk level",
                                     overview_ranks=SEVERITY),  # overviews keep the worst level
                   "confidence": CogWriter(names["confidence"], geo, description="confidence x 255")}
        try:
            for done, one in enumerate(run_windows(path, pairs), 1):
                core = pairs[one.n][0]
                writers["class"].write(core, one.ids)
                writers["risk"].write(core, one.risk)
                writers["confidence"].write(core, one.confidence)
                one.ids = one.risk = one.confidence = None
                got[one.n] = one
                if on_window:
                    on_window(done, len(pairs))
            if len(got) != len(pairs):
                raise RasterError(f"{path}: {len(pairs) - len(got)} of {len(pairs)} windows were not computed")
            t1 = time.perf_counter()
            for w in writers.values():
                w.finish()
        except BaseException:
            for w in writers.values():
                w.abort()
            raise
    ordered = [got[n] for n in range(len(pairs))]
    counts = sum((w.counts for w in ordered), np.zeros(256, np.int64))
    class_counts = sum((w.class_counts for w in ordered), np.zeros(256, np.int64))
    people = np.zeros(3)
    size = block_px(geo.width, geo.height)
    grid = np.zeros((2, math.ceil(geo.height / size), math.ceil(geo.width / size)))
    timings = {"inference": 0.0, "postprocess": 0.0, "risk": 0.0}
    for w in ordered:
        people += w.people
        (r, c), (_, bh, bw) = w.block_at, w.blocks.shape
        grid[:, r:r + bh, c:c + bw] += w.blocks
        for k, v in w.timings.items():
            timings[k] = timings.get(k, 0.0) + v
    plan = next((w.plan for w in ordered if w.plan is not None), None)
    zones = [z for w in ordered for z in w.zones]
    objects = sorted((o for w in ordered for o in w.objects), key=lambda o: -o["pixels"])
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
        "scale": plan, "buffers": buffers.to_dict(geo.gsd_m),
        "seen_share": seen / (geo.width * geo.height),
        "level_shares": shares, "max_level": max(present) if present else None,
        "class_shares": {name: float(class_counts[i] / seen) if seen else 0.0 for i, name in enumerate(CLASS_NAMES)},
        "expected_people": _people_summary(people, seen * geo.gsd_m ** 2 / 1e6),
        "people_grid": people_grid(grid, size, geo.gsd_m),
        "landing_zones": best, "probable_objects": objects, "timings_ms": {k: round(v, 1) for k, v in timings.items()},
        "workers": dict(Counter(w.worker or "this process" for w in ordered)),
        "files": {k: p.name for k, p in names.items()} | {"geojson": f"{stem}.geojson", "json": f"{stem}.json"},
    }
    props = {"name": stem, "max_level": info["max_level"], "level_shares": shares, "gsd_cm": round(geo.gsd_m * 100, 4),
             "crs": geo.crs, "source": path.name, "expected_people": info["expected_people"]}
    fc = collection(stem, [footprint_feature(geo.footprint, props)] +
                    [zone_feature(z["lon"], z["lat"], z, i) for i, z in enumerate(best, 1)] +
                    object_features(geo.pixel_to_wgs84, objects, stem),
                    {"model": info["model"]["name"], "risk_table": info["risk_table"]})
    _write(out_dir / f"{stem}.geojson", geojson_bytes(fc))
    _write(out_dir / f"{stem}.json", (json.dumps(info, indent=1) + "\n").encode())
    return info


PEOPLE_GRID_BASIS = ("each block's expected person area (m², sum of the calibrated P(person) x cell area on its seen "
                     "cells, of the windows' cores) and its seen pixels; its expected people are that area / "
                     "footprint_m2, with the interval area / footprint_range_m2[1] .. area / footprint_range_m2[0] "
                     "(app.risk.density); the blocks add up to the mosaic's expected_people")


def people_grid(grid: np.ndarray, size: int, gsd_m: float) -> dict:
    """The run's people grid as JSON: ``person_m2`` and ``seen_px`` per block of ``size`` raster pixels (rows from
    the raster's top, the last row and column cut by its edge), the person area to 6 significant digits (so the
    blocks add up to the whole mosaic's within a millionth of it), with what turns it into people."""
    return {"block_px": size, "rows": int(grid.shape[1]), "cols": int(grid.shape[2]), "pixel_m2": gsd_m ** 2,
            "person_m2": [[float(f"{v:.6g}") for v in row] for row in grid[0]],
            "seen_px": [[int(v) for v in row] for row in grid[1]],
            "footprint_m2": PERSON_FOOTPRINT_M2, "footprint_range_m2": list(FOOTPRINT_RANGE_M2),
            "basis": PEOPLE_GRID_BASIS}


def _people_summary(people: np.ndarray, seen_km2: float) -> dict:
    expected, low, high = (round(float(v), 2) for v in people)
    return {"expected": expected, "low": low, "high": high, "seen_km2": seen_km2,
            "density_per_km2": expected / seen_km2 if seen_km2 else None, "note": DENSITY_WARNING}
