"""Web Mercator map tiles of an orthomosaic's layers: standard XYZ tiles of EPSG:3857, 256 px, warped from the COG.

:mod:`app.geo.tiles` cuts a raster into tiles of its own pixels (a map in raster pixels, Leaflet's ``L.CRS.Simple``);
here tile ``(z, x, y)`` is the square of the Web Mercator grid every web map uses (``2 ** z`` tiles across the
world, ``x`` east from 180° W, ``y`` south from 85.05° N), so an orthomosaic's layers lie in place on a map with its
other features: the raster is warped into the tile (:func:`rasterio.warp.reproject`), the UTM grid's convergence
and the projections' scale undone, and the tile is transparent outside the mosaic.

The warp reads little at every zoom: it reads the window of the tile from the coarsest level of the COG (one of its
overviews, else the raster) whose cells are no larger than the tile's pixel (both measured in EPSG:3857 metres at
the mosaic's centre), so a tile pixel takes one to four cells of the level it reads. Nearest for the image, class
ids and confidence (ids stay ids); a level map whose overviews hold the worst level (tagged
:data:`app.geo.raster.WORST_OVERVIEWS`: the risk COG) is warped with GDAL's ``max`` on the
:data:`~app.risk.severity.SEVERITY` rank of its cells (nodata as rank 0, as :mod:`app.geo.mosaic` paints a risk
COG), so a tile pixel holds the worst level of every cell it meets and a one-pixel hazard shows at every zoom (the
overview holds it, and no cell of the level it reads is left out of the tile's pixels). Below the coarsest
overview (a low zoom) its cells are first brought down to blocks of a power of two no larger than the pixel
(:func:`app.risk.severity.worst_reduce`, blocks on the same grid for every tile): GDAL's ``max`` leaves out a source
of many cells a pixel that is under a pixel or two across (the whole mosaic at a low zoom); a block cut by the
raster's edge is warped whole, so there a hazard can reach less than a pixel past the edge.

Zooms: the mosaic's *native* zoom is the first whose pixel is no larger than a cell of the raster; tiles are made
from zoom 0 up to two zooms past it (:data:`ZOOMS_PAST_NATIVE`: four tile pixels a cell across), and a tile that
does not meet the mosaic's bounds is NotFound (404). :func:`tilejson` says so for a map (TileJSON 3.0.0).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import rasterio
from rasterio import Affine
from rasterio.enums import Resampling
from rasterio.transform import from_bounds
from rasterio.warp import reproject, transform_bounds
from rasterio.warp import transform as transform_points
from rasterio.windows import Window
from rasterio.windows import from_bounds as window_from_bounds

from app.errors import NotFound
from app.geo.footprint import WGS84
from app.geo.raster import gdal_env, has_worst_overviews
from app.geo.tiles import TILE
from app.risk.render import colorize_classes, colorize_levels, confidence_heatmap, encode_png
from app.risk.severity import SEVERITY, VALUE_BY_RANK, worst_reduce
from app.risk.taxonomy import IGNORE_INDEX

MERCATOR = "EPSG:3857"
HALF_WORLD_M = math.pi * 6378137.0
"""Half the Web Mercator world's width in EPSG:3857 metres: x and y run from -HALF_WORLD_M to HALF_WORLD_M."""
ZOOMS_PAST_NATIVE = 2


def tile_bounds(z: int, x: int, y: int) -> tuple[float, float, float, float]:
    """(west, south, east, north) of XYZ tile (z, x, y) in EPSG:3857 metres."""
    size = 2 * HALF_WORLD_M / 2 ** z
    west, north = -HALF_WORLD_M + x * size, HALF_WORLD_M - y * size
    return west, north - size, west + size, north


def pixel_m(z: int) -> float:
    """A tile pixel's side at zoom ``z`` in EPSG:3857 metres."""
    return 2 * HALF_WORLD_M / (TILE * 2 ** z)


@dataclass(frozen=True)
class MapGrid:
    """How a raster lies on the Web Mercator map: its ``bounds`` (west, south, east, north, EPSG:3857 metres), the
    side of its cell there (``cell_m``, at its centre), its ``native_zoom`` and the ``max_zoom`` tiles are made to."""

    bounds: tuple[float, float, float, float]
    cell_m: float
    native_zoom: int

    @property
    def max_zoom(self) -> int:
        return self.native_zoom + ZOOMS_PAST_NATIVE

    def meets(self, z: int, x: int, y: int) -> bool:
        """Whether tile (z, x, y) is one of the grid's (zoom 0 to :attr:`max_zoom`) and meets the raster's bounds."""
        if not (0 <= z <= self.max_zoom and 0 <= x < 2 ** z and 0 <= y < 2 ** z):
            return False
        w, s, e, n = tile_bounds(z, x, y)
        west, south, east, north = self.bounds
        return w < east and e > west and s < north and n > south


def map_grid(src) -> MapGrid:
    """The :class:`MapGrid` of an open georeferenced raster: its bounds warped to EPSG:3857 (edges densified) and the
    larger side of its centre cell there."""
    bounds = transform_bounds(src.crs, MERCATOR, *src.bounds, densify_pts=21)
    col, row = src.width / 2, src.height / 2
    xs, ys = zip(*(src.xy(row + dr, col + dc, offset="ul") for dr, dc in ((0, 0), (0, 1), (1, 0))))
    mx, my = transform_points(src.crs, MERCATOR, xs, ys)
    cell = max(math.hypot(mx[1] - mx[0], my[1] - my[0]), math.hypot(mx[2] - mx[0], my[2] - my[0]))
    native = max(0, math.ceil(math.log2(2 * HALF_WORLD_M / (TILE * cell)) - 1e-9))
    return MapGrid(tuple(bounds), cell, native)


def read_map_tile(path: Path, z: int, x: int, y: int, bands: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
    """(bands, TILE, TILE) samples of ``bands`` warped into XYZ tile (z, x, y) and the (TILE, TILE) mask of where
    they hold raster data (module docstring: nearest, or a worst-overview level map's worst level); NotFound for a
    tile that is not on the raster's grid (:meth:`MapGrid.meets`)."""
    with gdal_env(), rasterio.open(path) as src:
        grid = map_grid(src)
        if not grid.meets(z, x, y):
            raise NotFound(f"map tile {z}/{x}/{y} is off the orthomosaic (its tiles: zoom 0 to {grid.max_zoom}, "
                           "over its bounds)")
        worst = has_worst_overviews(src)
        level, factor = None, 1
        for i, f in enumerate(src.overviews(1)):
            if grid.cell_m * f <= pixel_m(z) * (1 + 1e-9):
                level, factor = i, f
        crs = src.crs
    box = tile_bounds(z, x, y)
    # cells brought down by a power of two where no overview is as coarse as the tile's pixel (a low zoom)
    block = 2 ** max(0, math.floor(math.log2(pixel_m(z) / (grid.cell_m * factor)) + 1e-9)) if worst else 1
    data, valid = np.zeros((len(bands), TILE, TILE), np.uint8), np.zeros((TILE, TILE), bool)
    with gdal_env(), rasterio.open(path, overview_level=level) if level is not None else rasterio.open(path) as src:
        window = _source_window(src, transform_bounds(MERCATOR, crs, *box, densify_pts=21), block)
        if window is None:
            return data, valid
        warp = {"src_crs": crs, "dst_crs": MERCATOR, "dst_transform": from_bounds(*box, TILE, TILE)}
        if worst:
            return _worst_warp(src.read(bands, window=window), src.window_transform(window), block, warp)
        stack = np.concatenate([src.read(bands, window=window), src.dataset_mask(window=window)[None]])
        out = np.zeros((len(bands) + 1, TILE, TILE), np.uint8)
        reproject(stack, out, src_transform=src.window_transform(window), resampling=Resampling.nearest, **warp)
    return out[:-1], out[-1] > 0


def _worst_warp(values: np.ndarray, transform, block: int, warp: dict) -> tuple[np.ndarray, np.ndarray]:
    """Level maps ``values`` (bands, h, w; their window's ``transform``) warped into the tile (``warp``: the CRSs,
    the tile's transform) with the worst level of every cell each tile pixel meets, and where any is known: each
    band brought down to ``block`` x ``block`` cells (:func:`~app.risk.severity.worst_reduce`; 1 but at a low zoom:
    module docstring) and warped with GDAL's ``max`` on the :data:`SEVERITY` ranks (+1: nodata 0)."""
    cells = np.stack([worst_reduce(band, SEVERITY, block) for band in values])
    out = np.zeros((len(values), TILE, TILE), np.uint8)
    reproject((SEVERITY[cells] + 1).astype(np.uint8), out, src_transform=transform * Affine.scale(block),
              src_nodata=0, dst_nodata=0, resampling=Resampling.max, **warp)
    return VALUE_BY_RANK[out], out[0] > 0


def _source_window(src, bounds, block: int) -> Window | None:
    """The whole-pixel window of ``src`` that covers ``bounds`` (in its CRS) and one pixel around, grown to whole
    ``block`` x ``block`` blocks (so every tile brings the same blocks down) and clipped to the raster; None where
    they do not meet."""
    w = window_from_bounds(*bounds, transform=src.transform)
    col0 = max(0, math.floor(w.col_off) - 1) // block * block
    row0 = max(0, math.floor(w.row_off) - 1) // block * block
    col1 = min(src.width, -(-(math.ceil(w.col_off + w.width) + 1) // block) * block)
    row1 = min(src.height, -(-(math.ceil(w.row_off + w.height) + 1) // block) * block)
    return Window(col0, row0, col1 - col0, row1 - row0) if col1 > col0 and row1 > row0 else None


def layer_rgba(layer: str, data: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """The (TILE, TILE, 4) RGBA of a tile of ``layer``'s samples ``data`` (image: 3 bands; class, risk, confidence:
    one) in the project's palettes: confidence as its heat map; transparent where ``valid`` is False and (class,
    risk) where the value is unknown."""
    if layer == "image":
        rgb = np.ascontiguousarray(data.transpose(1, 2, 0))
    else:
        values = data[0]
        if layer == "confidence":
            rgb = confidence_heatmap(values.astype(np.float32) / 255.0)
        else:
            rgb = colorize_classes(values) if layer == "class" else colorize_levels(values)
            valid = valid & (values != IGNORE_INDEX)
    return np.dstack([rgb, np.where(valid, 255, 0).astype(np.uint8)])


def layer_bands(path: Path, layer: str) -> tuple[int, ...]:
    """The bands a tile of ``layer`` reads from its COG at ``path``: RGB of the image (grey thrice), else band 1."""
    if layer != "image":
        return (1,)
    with gdal_env(), rasterio.open(path) as src:
        return (1, 2, 3) if src.count >= 3 else (1, 1, 1)


def map_tile_png(path: Path, layer: str, z: int, x: int, y: int) -> bytes:
    """XYZ tile (z, x, y) of ``layer`` (``image``, ``class``, ``risk``, ``confidence``: its COG at ``path``) as an
    RGBA PNG (:func:`layer_rgba`); NotFound for a tile off the raster's grid."""
    data, valid = read_map_tile(path, z, x, y, layer_bands(path, layer))
    return encode_png(layer_rgba(layer, data, valid), compression=1, flat=False)


def tilejson(path: Path, url: str, name: str) -> dict:
    """A TileJSON 3.0.0 document of the raster at ``path`` for a web map: ``url`` (its tiles' template),
    ``minzoom`` 0 (a risk layer's worst level holds at every zoom), ``maxzoom`` (two past ``native_zoom``, which it
    also gives), ``bounds`` (west, south, east, north in degrees) and ``center``."""
    with gdal_env(), rasterio.open(path) as src:
        grid = map_grid(src)
    west, south, east, north = transform_bounds(MERCATOR, WGS84, *grid.bounds)  # unrounded: a map asks no tile
    return {"tilejson": "3.0.0", "name": name, "tiles": [url], "scheme": "xyz", "minzoom": 0,  # the server lacks
            "maxzoom": grid.max_zoom, "native_zoom": grid.native_zoom, "bounds": [west, south, east, north],
            "center": [(west + east) / 2, (south + north) / 2, grid.native_zoom]}
