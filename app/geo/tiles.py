"""Square tiles of a raster for a web map in raster pixels (Leaflet's ``L.CRS.Simple``): one window per tile.

Zoom :func:`max_zoom` shows the raster at full resolution (one tile pixel = one raster pixel); each zoom level
below halves it. Tile ``(z, x, y)`` covers raster pixels ``x * span .. (x + 1) * span`` (``span = TILE * 2 **
(max_zoom - z)``) across and the same down, read decimated to ``TILE`` px (GDAL takes the overview nearest the
wanted resolution, so a low zoom of a COG reads little); an edge tile is padded (``valid`` False there).

A level map whose overviews hold the worst level (tagged :data:`app.geo.raster.WORST_OVERVIEWS`: an orthomosaic's
risk COG) is never sampled: its tile reads the window from the coarsest of its levels whose cells are no larger than
the tile's (an overview, or the raster when zoomed in) and brings it down to the tile with the worst level of each
block (:func:`app.risk.severity.worst_reduce` on its :data:`~app.risk.severity.SEVERITY`), so a one-pixel hazard
shows at every zoom; a tile pixel holds data where any of its cells does.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import rasterio
from rasterio.enums import Resampling
from rasterio.windows import Window

from app.geo.raster import gdal_env, has_worst_overviews
from app.risk.severity import SEVERITY, worst_reduce

TILE = 256


def max_zoom(width: int, height: int) -> int:
    """The zoom at which the raster is shown at full resolution: the smallest z whose 2**z tiles cover it."""
    return max(0, math.ceil(math.log2(max(width, height) / TILE)))


@dataclass(frozen=True)
class TileWindow:
    """Where tile (z, x, y) lies: the raster ``window`` it reads, the ``out`` (height, width) it fills of the
    ``TILE`` x ``TILE`` tile (its top-left part: the rest lies past the raster's edge) and the ``factor`` of raster
    pixels per tile pixel across (a power of two)."""

    window: Window
    out: tuple[int, int]
    factor: int


def tile_window(width: int, height: int, z: int, x: int, y: int) -> TileWindow | None:
    """The window of tile (z, x, y) of a ``width`` x ``height`` raster; None for a tile outside it (a zoom below 0
    or above :func:`max_zoom`, or a tile past the raster's right or bottom edge)."""
    top = max_zoom(width, height)
    if not 0 <= z <= top or x < 0 or y < 0:
        return None
    factor = 2 ** (top - z)
    span = TILE * factor
    col, row = x * span, y * span
    if col >= width or row >= height:
        return None
    w, h = min(span, width - col), min(span, height - row)
    return TileWindow(Window(col, row, w, h), (max(1, math.ceil(h / factor)), max(1, math.ceil(w / factor))), factor)


def read_tile(path: Path, where: TileWindow, bands: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
    """(bands, TILE, TILE) samples of ``bands`` over the tile ``where`` (nearest resampling: class ids stay ids; a
    worst-overview level map's worst level, module docstring) and the (TILE, TILE) mask of what holds raster data
    (inside the raster, and inside its own mask)."""
    oh, ow = where.out
    data = np.zeros((len(bands), TILE, TILE), np.uint8)
    valid = np.zeros((TILE, TILE), bool)
    with gdal_env(), rasterio.open(path) as src:
        if has_worst_overviews(src):
            data[:, :oh, :ow], valid[:oh, :ow] = _worst_tile(path, src.overviews(1), where, bands)
            return data, valid
        data[:, :oh, :ow] = src.read(bands, window=where.window, out_shape=(len(bands), oh, ow),
                                     resampling=Resampling.nearest)
        valid[:oh, :ow] = src.dataset_mask(window=where.window, out_shape=(oh, ow),
                                           resampling=Resampling.nearest) > 0
    return data, valid


def _worst_tile(path: Path, factors: list[int], where: TileWindow, bands: tuple[int, ...]):
    """The ``where.out`` samples and data mask of a worst-overview level map (module docstring): the window read
    from the overview of the largest factor (``factors``: the raster's, powers of two) no larger than the tile's,
    else from the raster, and reduced by what is left of the tile's factor."""
    level, f = None, 1
    for i, factor in enumerate(factors):
        if factor <= where.factor:
            level, f = i, factor
    w = where.window
    cells = Window(w.col_off // f, w.row_off // f, math.ceil(w.width / f), math.ceil(w.height / f))
    with rasterio.open(path, overview_level=level) if level is not None else rasterio.open(path) as src:
        values = [worst_reduce(band, SEVERITY, where.factor // f) for band in src.read(bands, window=cells)]
        seen = worst_reduce(src.dataset_mask(window=cells), np.arange(256), where.factor // f) > 0
    return np.stack(values), seen
