"""Small whole views of a large raster (an orthomosaic's COGs) read from its overviews, never from the raster.

:func:`read_level` reads the smallest level of a raster (one of its overviews, the raster itself only when no
overview is as large) that is at least as large as the view wanted, so a 256 px view of a 96 Mpx COG reads a few
hundred kilobytes; :func:`app.risk.severity.worst_pool` then brings a level map down to the view's size with the
**worst** level of each block of cells (the order of :data:`app.risk.severity.SEVERITY`: the higher level, a
probable ``L`` over an uncertain ``L``), so no hazard is averaged or sampled away on the last step. An
orthomosaic's risk COG holds the worst level in its overviews already (:class:`app.geo.raster.CogWriter` with
``overview_ranks``), so its view shows every hazard of the full-resolution map; the class and
confidence COGs' overviews are nearest-sampled.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import rasterio

from app.geo.raster import gdal_env


def _level(src, width: int, height: int) -> int | None:
    """The index of ``src``'s smallest overview at least ``width`` x ``height`` (None: the raster itself)."""
    level = None
    for i, factor in enumerate(src.overviews(1)):
        if math.ceil(src.width / factor) >= width and math.ceil(src.height / factor) >= height:
            level = i
    return level


def read_level(path: Path, width: int, height: int, bands: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
    """(bands, h, w) samples of ``bands`` and the (h, w) mask of what holds data (inside the raster's own mask or
    nodata) of the smallest level of the raster at ``path`` at least ``width`` x ``height`` (module docstring)."""
    with gdal_env():
        with rasterio.open(path) as src:
            level = _level(src, width, height)
        with rasterio.open(path, overview_level=level) if level is not None else rasterio.open(path) as src:
            return src.read(bands), src.dataset_mask() > 0
