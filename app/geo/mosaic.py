"""A risk GeoTIFF mosaic of photo footprints: every photo's level map warped onto one metric grid, written as a
Cloud-Optimized GeoTIFF with the risk palette as its colour table (QGIS shows it coloured).

The grid is north-up in the WGS 84 / UTM zone of the footprints' centre, its cells ``resolution_m`` square
(default: the finest GSD of the photos, coarsened until the grid fits :data:`MAX_MOSAIC_PX`; a resolution asked
for that does not fit is refused, :class:`MosaicError`, with the finest one that does), its bounds the
footprints' snapped out to whole cells. A photo's pixels map onto the ground through its footprint (the nadir
rectangle or a GeoTIFF's transform: the affine from the footprint's top-left, top-right and bottom-left metric
corners, in the footprint's own UTM zone) and are warped by :func:`rasterio.warp.reproject`: nearest where the
photo's pixels are at least as large as the grid's cells, the **worst** level of the pixels each cell covers where
they are smaller (the grid coarsened or asked coarser: a hazard smaller than a cell is never sampled away).
An orthomosaic's risk COG (:meth:`Mosaic.paint_raster`) is read at the coarsest of its levels (its overviews, or
the raster) whose cells are no larger than the grid's and always brought onto it with the worst level per cell,
strip by strip (its overviews keep the worst level too, :class:`app.geo.raster.CogWriter` with
``overview_ranks``; a run before they did has nearest-sampled ones, on which a hazard smaller than an overview's
cell can be missing already). The mosaic's own overviews keep the worst level.

Where footprints overlap, the **worst** level wins: the higher level it is treated as (an uncertain value
``UNCERTAIN_BASE + L`` counts as ``L``), and a probable ``L`` over an uncertain ``L``. Cells no photo covers are
255 (nodata). Memory: the grid (at most :data:`MAX_MOSAIC_PX` bytes) and one photo's map at a time (of an
orthomosaic: one strip of the level read, for :data:`STRIP_CELLS` cells of the grid).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import rasterio
from rasterio.enums import Resampling
from rasterio.transform import array_bounds
from rasterio.warp import reproject, transform_bounds
from rasterio.windows import Window
from rasterio.windows import transform as window_transform

from app.errors import DomainError
from app.geo.footprint import WGS84, transformer, utm_crs
from app.geo.raster import CogWriter, RasterGeo, gdal_env
from app.risk.decision import UNCERTAIN_BASE
from app.risk.severity import SEVERITY, VALUE_BY_RANK, worst
from app.risk.taxonomy import IGNORE_INDEX, NUM_LEVELS, level_palette

MAX_MOSAIC_PX = 64_000_000
"""Most cells of a mosaic grid (one byte each in memory)."""
STRIP_CELLS = 4_000_000
"""Grid cells warped at a time from an orthomosaic's risk COG (:meth:`Mosaic.paint_raster`)."""


class MosaicError(DomainError, ValueError):
    """A mosaic that cannot be made as asked; the message says why and what would do."""


def risk_colormap() -> dict[int, tuple[int, int, int]]:
    """A risk GeoTIFF's colour table: levels in their colours, uncertain values in their level's, others white."""
    pal = level_palette()
    colours = {v: tuple(int(c) for c in pal[v]) for v in range(256)}
    for lv in range(1, NUM_LEVELS):
        colours[UNCERTAIN_BASE + lv] = colours[lv]
    return colours


def pixel_affine(footprint_metric: dict, width: int, height: int) -> rasterio.Affine:
    """The affine from a ``width`` x ``height`` map's pixels (col, row) to its footprint's metric CRS."""
    ring = np.asarray(footprint_metric["coordinates"][0], float)
    tl, tr, bl = ring[0], ring[1], ring[3]
    (a, d), (b, e) = (tr - tl) / width, (bl - tl) / height
    return rasterio.Affine(a, b, tl[0], d, e, tl[1])


def _corners(footprint_metric: dict, crs: str) -> np.ndarray:
    ring = np.asarray(footprint_metric["coordinates"][0], float)[:4]
    if footprint_metric["crs"] == crs:
        return ring
    return np.stack(transformer(footprint_metric["crs"], crs).transform(ring[:, 0], ring[:, 1]), axis=1)


def _cells(box: tuple[float, float, float, float], r: float) -> int:
    """Cells of a grid of ``r`` m snapped out around ``box`` (x0, y0, x1, y1)."""
    x0, y0, x1, y1 = box
    return (math.ceil(x1 / r) - math.floor(x0 / r)) * (math.ceil(y1 / r) - math.floor(y0 / r))


def _fitting(box: tuple[float, float, float, float], max_px: int) -> float:
    """The finest resolution (m, 4 decimals, rounded up) whose grid around ``box`` has at most ``max_px`` cells."""
    x0, y0, x1, y1 = box
    r = math.ceil(math.sqrt((x1 - x0) * (y1 - y0) / max_px) * 1e4) / 1e4
    while _cells(box, r) > max_px:
        r = math.ceil(r * 1.01 * 1e4) / 1e4
    return r


def _source_window(src, box: tuple[float, float, float, float]) -> Window | None:
    """The window of raster ``src`` around ``box`` (in its CRS) with a pixel more on each side, clipped (None:
    outside it)."""
    x0, y0, x1, y1 = box
    cols, rows = zip(*(~src.transform @ (x, y) for x, y in ((x0, y0), (x0, y1), (x1, y0), (x1, y1))))
    col0, row0 = max(0, math.floor(min(cols)) - 1), max(0, math.floor(min(rows)) - 1)
    col1, row1 = min(src.width, math.ceil(max(cols)) + 1), min(src.height, math.ceil(max(rows)) + 1)
    return Window(col0, row0, col1 - col0, row1 - row0) if col1 > col0 and row1 > row0 else None


def _strips(span: Window) -> list[Window]:
    """``span`` cut into strips of whole rows of at most :data:`STRIP_CELLS` cells (at least one row each)."""
    step = max(1, STRIP_CELLS // span.width)
    end = span.row_off + span.height
    return [Window(span.col_off, row, span.width, min(step, end - row)) for row in range(span.row_off, end, step)]


class Mosaic:
    """The grid of the footprints ``footprints_metric`` (``{"crs", "coordinates"}``) at ``resolution_m`` (None: the
    finest of ``gsds_m``, coarsened to fit ``max_px``); :meth:`paint` each map, then :meth:`write`."""

    def __init__(self, footprints_metric: Sequence[dict], gsds_m: Sequence[float], resolution_m: float | None = None,
                 max_px: int = MAX_MOSAIC_PX):
        if not footprints_metric:
            raise MosaicError("no footprint to make a mosaic of")
        centres = np.array([np.mean(transformer(f["crs"], WGS84).transform(*_corners(f, f["crs"]).T), axis=1)
                            for f in footprints_metric])
        lon, lat = centres.mean(axis=0)
        self.crs = utm_crs(float(lon), float(lat))
        pts = np.concatenate([_corners(f, self.crs) for f in footprints_metric])
        (x0, y0), (x1, y1) = pts.min(axis=0), pts.max(axis=0)
        box = (x0, y0, x1, y1)
        self.coarsened = False
        if resolution_m is None:
            resolution_m = min(gsds_m)
            if _cells(box, resolution_m) > max_px:
                resolution_m, self.coarsened = _fitting(box, max_px), True
        elif not (math.isfinite(resolution_m) and resolution_m > 0):
            raise MosaicError(f"resolution_m must be a positive number of metres, got {resolution_m}")
        if (n := _cells(box, resolution_m)) > max_px:
            raise MosaicError(f"a mosaic at {resolution_m:g} m per cell would be {n / 1e6:.1f} Mpx, over the limit "
                              f"of {max_px / 1e6:.0f} Mpx: ask for resolution_m of at least "
                              f"{_fitting(box, max_px):g}")
        self.resolution_m = float(resolution_m)
        self.left = math.floor(x0 / resolution_m) * resolution_m
        self.top = math.ceil(y1 / resolution_m) * resolution_m
        self.width = math.ceil(x1 / resolution_m) - math.floor(x0 / resolution_m)
        self.height = math.ceil(y1 / resolution_m) - math.floor(y0 / resolution_m)
        self.transform = rasterio.Affine(resolution_m, 0.0, self.left, 0.0, -resolution_m, self.top)
        self.grid = np.full((self.height, self.width), IGNORE_INDEX, np.uint8)

    def _span(self, box: tuple[float, float, float, float]) -> Window | None:
        """The grid's window around ``box`` (x0, y0, x1, y1 in the grid's CRS), clipped; None outside the grid."""
        c0, r0 = ~self.transform @ (box[0], box[3])
        c1, r1 = ~self.transform @ (box[2], box[1])
        col0, row0 = max(0, math.floor(c0)), max(0, math.floor(r0))
        col1, row1 = min(self.width, math.ceil(c1)), min(self.height, math.ceil(r1))
        return Window(col0, row0, col1 - col0, row1 - row0) if col1 > col0 and row1 > row0 else None

    def _warp(self, levels: np.ndarray, src_transform, src_crs: str, window: Window, worst_cells: bool) -> None:
        """Warp the level map ``levels`` (``src_transform``, ``src_crs``) onto ``window`` of the grid, the worse
        level winning: nearest, or with ``worst_cells`` the worst of the source pixels each cell covers (GDAL's
        ``max`` on the :data:`SEVERITY` ranks, nodata as 0, so its order is the overlap's)."""
        part = np.zeros((window.height, window.width), np.uint8)
        if worst_cells:
            src, nodata, resampling = (SEVERITY[levels] + 1).astype(np.uint8), 0, Resampling.max
        else:
            src, nodata, resampling = np.ascontiguousarray(levels, np.uint8), IGNORE_INDEX, Resampling.nearest
            part[:] = IGNORE_INDEX
        with gdal_env():
            reproject(src, part, src_transform=src_transform, src_crs=src_crs, src_nodata=nodata,
                      dst_transform=window_transform(window, self.transform), dst_crs=self.crs, dst_nodata=nodata,
                      resampling=resampling)
        rows, cols = window.toslices()
        worst(self.grid[rows, cols], VALUE_BY_RANK[part] if worst_cells else part)

    def paint(self, levels: np.ndarray, footprint_metric: dict) -> None:
        """Warp one photo's level map (any size of the photo, 255 unknown) onto the grid, the worse level winning
        (module docstring: the worst of the pixels a cell covers where they are smaller than the cell)."""
        pts = _corners(footprint_metric, self.crs)
        window = self._span((pts[:, 0].min(), pts[:, 1].min(), pts[:, 0].max(), pts[:, 1].max()))
        if window is None:
            return
        h, w = levels.shape
        affine = pixel_affine(footprint_metric, w, h)
        pixel_m = min(math.hypot(affine.a, affine.d), math.hypot(affine.b, affine.e))
        self._warp(levels, affine, footprint_metric["crs"], window, pixel_m < self.resolution_m * (1 - 1e-9))

    def paint_raster(self, path: Path, gsd_m: float) -> dict:
        """Warp a georeferenced level map (an orthomosaic's risk COG at ``gsd_m`` m per pixel: 0..5, uncertain
        ``UNCERTAIN_BASE + L``, 255 nodata) onto the grid, the worse level winning: read at the coarsest level whose
        cells are no larger than the grid's (one of its overviews, else the raster) and brought onto the grid with
        the worst level of the cells each grid cell covers, :data:`STRIP_CELLS` grid cells at a time. Returns what
        was read: ``overview`` (its index, None: the raster), ``factor`` and ``cell_m``."""
        with gdal_env():
            with rasterio.open(path) as src:
                level, factor = None, 1
                for i, f in enumerate(src.overviews(1)):
                    if gsd_m * f <= self.resolution_m * (1 + 1e-9):
                        level, factor = i, f
            with rasterio.open(path, overview_level=level) if level is not None else rasterio.open(path) as src:
                span = self._span(transform_bounds(src.crs, self.crs, *src.bounds, densify_pts=21))
                for strip in _strips(span) if span is not None else []:
                    box = array_bounds(strip.height, strip.width, window_transform(strip, self.transform))
                    read = _source_window(src, transform_bounds(self.crs, src.crs, *box, densify_pts=21))
                    if read is not None:
                        self._warp(src.read(1, window=read), src.window_transform(read), src.crs, strip, True)
        cell_m = gsd_m * factor
        return {"overview": level, "factor": factor, "cell_m": cell_m}

    def georeference(self) -> RasterGeo:
        return RasterGeo(self.crs, tuple(self.transform[:6]), self.width, self.height, self.resolution_m, {})

    def write(self, path: Path, tags: dict[str, str] | None = None) -> None:
        """The grid as a COG at ``path`` (risk palette, nodata 255, ``tags`` as dataset metadata)."""
        with gdal_env():
            writer = CogWriter(path, self.georeference(), IGNORE_INDEX, risk_colormap(),
                               "risk level (the worst where photos overlap)", overview_ranks=SEVERITY)
            try:
                writer.dst.update_tags(**(tags or {}))
                writer.write(Window(0, 0, self.width, self.height), self.grid)
                writer.finish()
            except BaseException:
                writer.abort()
                raise
