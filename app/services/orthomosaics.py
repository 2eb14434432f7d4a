"""Orthomosaics on the server: a large georeferenced GeoTIFF upload stored as it came (streamed to disk, checked
with rasterio), run window by window into Cloud-Optimized GeoTIFFs in the store (the ``ortho`` job), and served
as map tiles of the image and of every layer.

* :func:`spool`: a TIFF part of an upload copied to a temp file in the store while hashed (never in memory);
  an orthomosaic when it has a CRS and geotransform and more than ``Settings.ortho_min_pixels`` pixels, checked
  by :func:`app.geo.raster.check_orthomosaic` (8-bit, 1/3/4 bands, ``max_ortho_pixels``);
  :func:`store` makes it a media (kind ``ortho``; footprint and GSD from the geotransform; JPEG previews read
  decimated), whose prediction is an ``ortho`` job (``processing.queue_prediction``).
* :func:`run` (the job): :func:`app.geo.orthomosaic.predict_orthomosaic` under the default risk table, the
  shipped decision rule and the default safety buffers, its class, risk and confidence COGs kept as
  ``ortho/<sha>_<prediction>-<layer>.tif``, an image COG (``<sha>_image``) when the upload is not tiled with
  overviews; progress per window; a cancel stops it at the next window. Its job's result keeps the run's
  figures, its people grid among them (the expected people per block of the mosaic: the volume's count).
* :func:`tile_png`: tile (z, x, y) of a layer (:mod:`app.geo.tiles`) coloured with the project's palettes.
* :func:`overview_png`: the run's risk layer (or the image with it drawn over) as one small PNG of at most
  :data:`OVERVIEW_MAX_PX`, read from the COGs' overviews (:mod:`app.geo.overviews`): the report's overview and
  the flight map's hover preview (the map lays the risk in place from :mod:`app.geo.map_tiles`).
* :func:`domain_check`: the run's validated-domain check (:func:`app.ml.domain.check_score`, the photos' rule and
  wording): the transform's GSD through the run's scale plan against the card's validated range, and the mean
  uncertainty over the seen ground from the confidence COG's overview; stored on the prediction.
"""

from __future__ import annotations

import hashlib
import shutil
import tempfile
from collections.abc import Callable
from dataclasses import dataclass, fields
from functools import lru_cache
from pathlib import Path
from typing import BinaryIO

import cv2
import numpy as np
import rasterio
from rasterio.enums import Resampling
from sqlalchemy.orm import Session

from app import models
from app.config import Settings
from app.geo import features
from app.geo.footprint import pixel_to_wgs84
from app.geo.map_tiles import layer_bands, layer_rgba
from app.geo.objects import NOT_ASSESSABLE
from app.geo.orthomosaic import WindowRunner, predict_orthomosaic, recipe
from app.geo.overviews import read_level
from app.geo.raster import (
    RasterGeo,
    check_orthomosaic,
    gdal_env,
    georef_record,
    image_cog,
    is_georeferenced,
    is_tiled_with_overviews,
)
from app.geo.tiles import TILE, max_zoom, read_tile, tile_window
from app.maps.layers import OVERLAY_ALPHA
from app.maps.previews import PREVIEW_SIZES
from app.maps.zones import DEFAULT_RADIUS_M
from app.ml.domain import check_score
from app.ml.processing import fit_longest
from app.ml.scale_policy import ScalePlan
from app.risk.buffers import DEFAULT as DEFAULT_BUFFERS
from app.risk.decision import default_rule
from app.risk.render import colorize_levels, encode_jpeg, encode_png, overlay
from app.risk.severity import worst_pool
from app.risk.taxonomy import CLASS_NAMES, IGNORE_INDEX
from app.risk.zone_params import ZoneParams
from app.services import jobs, risk_tables
from app.services.errors import Conflict, Invalid, NotFound
from app.services.predictions import ModelHandle
from app.storage import Storage
from app.vocabulary import JobStatus, MediaKind

LAYERS = ("class", "risk", "confidence")
"""The COGs a finished ortho job keeps (and the tile layers besides ``image``)."""
OVERVIEW_LAYERS = ("risk", "overlay")
"""The whole-image layer PNGs an orthomosaic has (:func:`overview_png`); its other layers are tiles only."""
OVERVIEW_MAX_PX = 1024
"""The longest side of an orthomosaic's whole-image layer PNG (a view for the flight map, not the map)."""
TIFF_MAGIC = (b"II*\0", b"MM\0*", b"II+\0", b"MM\0+")  # classic and BigTIFF, both byte orders
CHUNK = 1024 * 1024


@dataclass
class Spooled:
    """An orthomosaic upload in its temp file ``tmp`` (in the store), with its sha256, size and georeference."""

    tmp: Path
    sha256: str
    size: int
    geo: RasterGeo

    def discard(self) -> None:
        self.tmp.unlink(missing_ok=True)


def _copy_hashed(stream: BinaryIO, target: Path) -> tuple[str, int]:
    digest, size = hashlib.sha256(), 0
    with target.open("wb") as out:
        while chunk := stream.read(CHUNK):
            digest.update(chunk)
            out.write(chunk)
            size += len(chunk)
    return digest.hexdigest(), size


def _pixels(path: Path) -> int:
    with gdal_env(), rasterio.open(path) as src:
        return src.width * src.height


def spool(storage: Storage, settings: Settings, name: str, stream: BinaryIO | None) -> Spooled | None:
    """The upload ``stream`` of file ``name`` as an orthomosaic in a temp file of the store, or None when it is
    not one (not a TIFF, no georeference, or not more than ``settings.ortho_min_pixels``: an image then);
    :class:`RasterError` (the file is refused, naming why) for a georeferenced TIFF that cannot be run."""
    if stream is None:
        return None
    stream.seek(0)
    if stream.read(4) not in TIFF_MAGIC:
        return None
    stream.seek(0)
    tmp = storage.temp_file("image")
    try:
        sha, size = _copy_hashed(stream, tmp)
        if not is_georeferenced(tmp) or _pixels(tmp) <= settings.ortho_min_pixels:
            tmp.unlink()
            return None
        return Spooled(tmp, sha, size, check_orthomosaic(tmp, name, settings.max_ortho_pixels))
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def original_path(storage: Storage, media: models.Media) -> Path:
    return storage.path("image", media.sha256, ".tif")


def _previews(storage: Storage, sha: str, path: Path, geo: RasterGeo) -> list[int]:
    """The preview JPEGs (``<sha>_<size>``) of the levels :data:`PREVIEW_SIZES` smaller than the raster, from one
    decimated read of the largest (GDAL reads overviews when there are some)."""
    sizes = [s for s in PREVIEW_SIZES if s < max(geo.width, geo.height)]
    if not sizes:
        return []
    w, h = fit_longest(geo.width, geo.height, sizes[-1])
    with gdal_env(), rasterio.open(path) as src:
        bands = (1, 2, 3) if src.count >= 3 else (1, 1, 1)
        big = np.ascontiguousarray(src.read(bands, out_shape=(3, h, w), resampling=Resampling.average)
                                   .transpose(1, 2, 0))
    for size in sizes:
        small = big if size == sizes[-1] else cv2.resize(big, fit_longest(w, h, size), interpolation=cv2.INTER_AREA)
        storage.put("preview", encode_jpeg(small, 85), name=f"{sha}_{size}")
    return sizes


def store(session: Session, storage: Storage, flight: models.Flight, item: Spooled, name: str) -> models.Media:
    """Move the spooled orthomosaic into the store as its original and add its media (the caller queues its
    ortho job: ``processing.queue_prediction``)."""
    path = storage.adopt(item.tmp, "image", item.sha256, ".tif")
    geo = item.geo
    media = models.Media(
        flight=flight, kind=MediaKind.ORTHO, filename=name, mime="image/tiff", width=geo.width, height=geo.height,
        size_bytes=item.size, sha256=item.sha256, preview_sizes=_previews(storage, item.sha256, path, geo),
        georef=georef_record(geo))
    session.add(media)
    return media


def output_path(storage: Storage, media: models.Media, pred_id: int, layer: str) -> Path:
    """Where prediction ``pred_id`` of orthomosaic ``media`` keeps its ``layer`` COG (``image``: the image COG)."""
    if layer == "image":
        return storage.path("ortho", f"{media.sha256}_image")
    return storage.path("ortho", f"{media.sha256}_{pred_id}-{layer}")


class _Stopped(Exception):
    """The job was cancelled, or the process is stopping: the run ends at this window."""


def _image_cog(storage: Storage, media: models.Media) -> None:
    """The image COG tiles are read from, when the upload is not itself tiled with overviews."""
    src, out = original_path(storage, media), output_path(storage, media, 0, "image")
    if not out.exists() and not is_tiled_with_overviews(src):
        out.parent.mkdir(parents=True, exist_ok=True)
        image_cog(src, out)


FanOut = Callable[[dict, Path, tuple], WindowRunner]
"""``fan_out(recipe, out_dir, here)``: the runner that spreads a run's windows over other processes
(:func:`app.geo.orthomosaic.recipe`; its folder in ``out_dir``; ``here``: the run's loaded segmenter, table,
rule, buffers and zone parameters, for the windows it computes itself). A ``groundrisk worker`` hands its jobs
``app.jobs.orthomosaic_tasks.for_jobs`` (``Runtime.fan_out``); the embedded worker none."""


def run(session: Session, storage: Storage, settings: Settings, model: ModelHandle, job: models.Job,
        stopping: Callable[[], bool], fan_out: FanOut | None = None) -> None:
    """Do ortho ``job`` (claimed): the image COG if needed, then the windows into the layer COGs (computed here,
    or with ``fan_out`` by the Celery workers and this job together, merged here: the same outputs); finish it
    with the run's summary (``workers``: who computed how many windows), or stop it at a window on cancel or
    shutdown (no window is sent or waited for after that, and the windows' folder goes with the run's)."""
    if model.segmenter is None:
        raise RuntimeError(model.status)
    segmenter = model.segmenter
    media, pred = job.media, job.prediction
    table = risk_tables.resolve(session)
    here = (segmenter, table, default_rule(), DEFAULT_BUFFERS, ZoneParams(radius_m=DEFAULT_RADIUS_M))
    jobs.progress(session, job, 0.02, "tiling the image")
    _image_cog(storage, media)
    def on_window(done: int, n: int) -> None:
        jobs.progress(session, job, 0.05 + 0.9 * done / n, f"window {done} of {n}")
        if stopping() or jobs.cancelling(session, job):
            raise _Stopped(f"after window {done} of {n}")

    settings.temp_dir.mkdir(parents=True, exist_ok=True)
    out = Path(tempfile.mkdtemp(prefix="ortho-", dir=settings.temp_dir))
    path = original_path(storage, media)
    try:
        windows = None if fan_out is None else fan_out(recipe(path, *here), out, here)
        info = predict_orthomosaic(path, out, "ortho", *here, window=settings.ortho_window_px, on_window=on_window,
                                   run_windows=windows)
        for layer in LAYERS:
            storage.adopt(out / f"ortho.{layer}.tif", "ortho", f"{media.sha256}_{pred.id}-{layer}")
    except _Stopped as exc:
        jobs.stop(session, job, str(exc), shutdown=stopping())
        return
    finally:
        shutil.rmtree(out, ignore_errors=True)
    pred.class_shares = [info["class_shares"][c] for c in CLASS_NAMES]
    pred.timings_ms, pred.scale = info["timings_ms"], info["scale"]
    pred.model_name, pred.model_version = info["model"]["name"], info["model"]["version"]
    pred.model_sha256 = info["model"]["sha256"]
    pred.domain = domain_check(storage, media, pred.id, info["scale"], segmenter.card.extra.get("domain"))
    keep = ("size", "windows", "window_px", "margin_px", "seen_share", "level_shares", "max_level",
            "expected_people", "people_grid", "landing_zones", "probable_objects", "risk_table", "decision_rule",
            "buffers", "workers")
    jobs.finish(session, job, {k: info[k] for k in keep})


def domain_check(storage: Storage, media: models.Media, pred_id: int, plan: dict | None,
                 card_domain: dict | None) -> dict | None:
    """The validated-domain check of run ``pred_id`` (module docstring) as a prediction stores it
    (``DomainCheck.to_dict()`` plus ``score_from``); None when the run saw no ground (no window had a plan).

    A photo's score is the mean ``1 - top-1 p`` of its 1/4-resolution probabilities; an orthomosaic keeps none,
    so its score is the mean ``1 - confidence`` (the top-1 p at full resolution, 8-bit) over the seen cells of
    the confidence COG's overview of at most :data:`OVERVIEW_MAX_PX` (on 10 SDD val images the two differ by
    -0.001 on average, at most 0.002: docs/geo.md)."""
    if plan is None:
        return None
    w, h = fit_longest(media.width, media.height, min(OVERVIEW_MAX_PX, max(media.width, media.height)))
    (conf,), _ = read_level(output_path(storage, media, pred_id, "confidence"), w, h, (1,))
    (ids,), _ = read_level(output_path(storage, media, pred_id, "class"), w, h, (1,))
    seen = ids != IGNORE_INDEX
    if not seen.any():
        return None
    score = 1.0 - float(conf[seen].mean()) / 255.0
    scale = ScalePlan(**{f.name: plan[f.name] for f in fields(ScalePlan) if f.name in plan})
    return check_score(score, scale, card_domain).to_dict() | {
        "score_from": f"the confidence COG's {conf.shape[1]}x{conf.shape[0]} overview (seen ground)"}


def latest_run(media: models.Media) -> tuple[models.Prediction | None, dict]:
    """(the orthomosaic's latest finished prediction, its job's result); (None, {}) before one finished."""
    pred = next((p for p in reversed(media.predictions) if p.status == JobStatus.DONE), None)
    return pred, (pred.job.result if pred is not None and pred.job else None) or {}


def zone_features(media: models.Media) -> list[dict]:
    """The landing zones of the orthomosaic's latest finished run (degrees in its job's result) as GeoJSON points
    (``NAME zone RANK``), none before one finished."""
    _, result = latest_run(media)
    return [features.zone_feature(z["lon"], z["lat"], z, rank,
                                  {"media_id": media.id, "name": f"{media.filename} zone {rank}"})
            for rank, z in enumerate(result.get("landing_zones", []), 1)]


def object_features(media: models.Media, georef: dict) -> list[dict]:
    """The probable people and vehicles of the orthomosaic's latest finished run (raster pixels in its job's
    result, :mod:`app.geo.objects`) as GeoJSON points through its transform (``georef``: ``media.georef``); a
    run outside the validated domain (:func:`domain_check`) counts no one (``NOT_ASSESSABLE``), whatever its
    windows said; none before a run finished, and none of runs made before objects were kept."""
    pred, result = latest_run(media)
    found = [dict(o) for o in result.get("probable_objects", [])]
    if pred is not None and (pred.domain or {}).get("in_domain") is False:
        for o in found:
            if o["kind"] == "person":
                o["expected"], o["count_note"] = None, NOT_ASSESSABLE
    return features.object_features(lambda c, r: pixel_to_wgs84(georef, media.width, media.height, c, r), found,
                                    media.filename, {"media_id": media.id, "url": f"/media/{media.id}",
                                                     "map": "orthomosaic run"})


def _done_prediction(media: models.Media) -> models.Prediction:
    pred = next((p for p in reversed(media.predictions) if p.status == JobStatus.DONE), None)
    if pred is None:
        raise Conflict(f"media {media.id}: no finished run of this orthomosaic yet")
    return pred


def tile_source(storage: Storage, media: models.Media, layer: str) -> tuple[Path, str]:
    """(COG path, version tag for the ETag) of ``layer`` of orthomosaic ``media``."""
    if media.kind != MediaKind.ORTHO:
        raise NotFound(f"media {media.id} is not an orthomosaic: it has no tiles (its layers are whole PNGs)")
    if layer == "image":
        cog = output_path(storage, media, 0, "image")
        return (cog if cog.exists() else original_path(storage, media)), media.sha256
    pred = _done_prediction(media)
    return output_path(storage, media, pred.id, layer), f"{media.sha256}-{pred.id}"


def overview_png(storage: Storage, media: models.Media, layer: str, size: int | None) -> tuple[bytes, str]:
    """(PNG, version tag for the ETag) of ``layer`` (:data:`OVERVIEW_LAYERS`) of orthomosaic ``media``'s latest
    finished run at ``size`` px on the long side (the raster's if smaller): ``risk`` in the risk palette
    (:func:`app.risk.severity.worst_pool` of the risk COG's overview: the worst level of each block), ``overlay``
    that risk drawn over the image's overview as the photos' overlay is; RGBA, transparent outside the mosaic.
    Conflict (409) for another layer, for no ``size`` (the whole raster: its tiles) and while no run finished;
    Invalid (422) for a ``size`` over :data:`OVERVIEW_MAX_PX`."""
    tiles = f"/api/media/{media.id}/tiles/{{layer}}/{{z}}/{{x}}/{{y}}.png"
    if layer not in OVERVIEW_LAYERS or size is None:
        raise Conflict(f"media {media.id} is an orthomosaic: its layers are its tiles ({tiles}); the risk and "
                       f"overlay layers also come whole as an overview, with ?size= up to {OVERVIEW_MAX_PX}")
    if size > OVERVIEW_MAX_PX:
        raise Invalid(f"size {size}: an orthomosaic's {layer} layer comes whole up to {OVERVIEW_MAX_PX} px "
                      f"(its tiles: {tiles})")
    pred = _done_prediction(media)
    w, h = fit_longest(media.width, media.height, min(size, max(media.width, media.height)))
    image = tile_source(storage, media, "image")[0] if layer == "overlay" else None
    png = _overview(output_path(storage, media, pred.id, "risk"), image, w, h)
    return png, f"{media.sha256}-{pred.id}-{layer}-{w}x{h}"


@lru_cache(maxsize=32)
def _overview(risk_cog: Path, image: Path | None, w: int, h: int) -> bytes:
    """:func:`overview_png`'s PNG (the risk alone, or over ``image``); cached by its files (a run's never change)."""
    (values,), _ = read_level(risk_cog, w, h, (1,))
    levels = worst_pool(values, h, w)
    rgb = colorize_levels(levels)
    seen = levels != IGNORE_INDEX  # the mosaic: the risk COG's nodata is what lies outside it
    if image is not None:
        with gdal_env(), rasterio.open(image) as src:
            bands = (1, 2, 3) if src.count >= 3 else (1, 1, 1)
        data, _ = read_level(image, w, h, bands)
        base = cv2.resize(np.ascontiguousarray(data.transpose(1, 2, 0)), (w, h), interpolation=cv2.INTER_AREA)
        rgb = overlay(base, rgb, OVERLAY_ALPHA)
    return encode_png(np.dstack([rgb, np.where(seen, 255, 0).astype(np.uint8)]), flat=False)


def tile_png(path: Path, media: models.Media, layer: str, z: int, x: int, y: int) -> bytes:
    """Tile (z, x, y) of ``layer`` as an RGBA PNG: the image, class ids and risk levels in the project's palettes,
    confidence as its heat map; transparent past the raster's edge, outside the mosaic and (class, risk) where
    unknown. NotFound for a tile outside the raster."""
    where = tile_window(media.width, media.height, z, x, y)
    if where is None:
        raise NotFound(f"tile {z}/{x}/{y} lies outside orthomosaic {media.id} (zoom 0 to "
                       f"{max_zoom(media.width, media.height)})")
    data, valid = read_tile(path, where, layer_bands(path, layer))
    return encode_png(layer_rgba(layer, data, valid).reshape(TILE, TILE, 4), compression=1, flat=False)
