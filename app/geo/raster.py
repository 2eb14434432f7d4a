"""GeoTIFFs: an orthomosaic's georeference (CRS, transform, GSD from the transform, footprint) and
Cloud-Optimized GeoTIFF outputs written window by window (never a whole raster in memory).

:class:`CogWriter` writes windows into a tiled temporary GeoTIFF with the input's CRS, transform and size,
builds its overviews and copies it into a COG (internal tiles + overviews) moved into place atomically. GDAL's
block cache is capped at :data:`GDAL_CACHE_MB` so memory stays flat as rasters grow. A level map's overviews
(``overview_ranks``: a rank per value) hold the highest-ranked value of the cells each overview cell covers, so a
hazard of one pixel is in every overview (:func:`app.risk.severity.worst_halve`); the COG says so in its
``OVERVIEW_RESAMPLING`` tag (:data:`WORST_OVERVIEWS`), which the tile reader follows (:mod:`app.geo.tiles`).
"""

from __future__ import annotations

import math
import os
import warnings
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import rasterio
from rasterio.enums import Resampling
from rasterio.errors import NotGeoreferencedWarning, RasterioError
from rasterio.shutil import copy
from rasterio.windows import Window
from rio_cogeo.cogeo import cog_translate, get_maximum_overview_level
from rio_cogeo.profiles import cog_profiles

from app.errors import DomainError
from app.geo.footprint import WGS84, transformer, utm_crs
from app.risk.severity import worst_halve

# Plain TIFFs are opened on purpose (is_georeferenced tells them from GeoTIFFs): rasterio's warning about them is
# silenced once for the process. Not per call with warnings.catch_warnings(): that swaps the process's filter list
# and is not thread-safe, and the server opens rasters on several threads at once.
warnings.filterwarnings("ignore", category=NotGeoreferencedWarning)

GDAL_CACHE_MB = 64
BLOCK = 512
ZLEVEL = 1
"""DEFLATE level of every written raster: level 1 translated a noisy synthetic 12000 x 8000 class-like band into a
COG in 5 s against 25 s at the default 6 (AMD EPYC Zen 5, 2 shared cores)."""
WORST_OVERVIEWS = "WORST_SEVERITY"
"""``OVERVIEW_RESAMPLING`` tag of a COG whose overviews hold the worst value of the cells each cell covers."""


def has_worst_overviews(src) -> bool:
    """Whether the open raster ``src`` is tagged :data:`WORST_OVERVIEWS` (an orthomosaic's risk COG)."""
    return src.tags().get("OVERVIEW_RESAMPLING") == WORST_OVERVIEWS


STRIP_CELLS = 8_000_000
"""Cells of the level below read at a time while an overview is rewritten (:class:`CogWriter`; 8 MB)."""


class RasterError(DomainError, ValueError):
    """A raster that cannot be used as an orthomosaic; the message names the file."""


def gdal_env() -> rasterio.Env:
    """The GDAL settings every raster read and write here runs under (a bounded block cache)."""
    return rasterio.Env(GDAL_CACHEMAX=GDAL_CACHE_MB, GDAL_NUM_THREADS=1)


@dataclass(frozen=True)
class RasterGeo:
    """Where a raster lies: ``crs`` (``EPSG:n`` or WKT), ``transform`` (affine a, b, c, d, e, f: x = a col +
    b row + c), size, ``gsd_m`` (ground metres per pixel from the transform) and the EPSG:4326 ``footprint``."""

    crs: str
    transform: tuple[float, ...]
    width: int
    height: int
    gsd_m: float
    footprint: dict

    def to_dict(self) -> dict:
        return asdict(self) | {"gsd_cm": round(self.gsd_m * 100, 4), "gsd_source": "geotransform"}

    def pixel_to_wgs84(self, cols, rows) -> tuple[np.ndarray, np.ndarray]:
        """(lon, lat) of pixel positions (col, row; pixel centres at +0.5)."""
        a, b, c, d, e, f = self.transform
        cols, rows = np.asarray(cols, float), np.asarray(rows, float)
        return transformer(self.crs, WGS84).transform(a * cols + b * rows + c, d * cols + e * rows + f)


def _crs_name(crs) -> str:
    epsg = crs.to_epsg()
    return f"EPSG:{epsg}" if epsg else crs.to_wkt()


def is_georeferenced(path: str | Path) -> bool:
    """Whether ``path`` opens as a raster with a CRS and a non-identity transform."""
    try:
        with gdal_env(), rasterio.open(path) as src:
            return src.crs is not None and not src.transform.is_identity
    except (RasterioError, OSError):
        return False


def georeference_of(src) -> RasterGeo:
    """The :class:`RasterGeo` of an open rasterio dataset (RasterError when it has none)."""
    if src.crs is None or src.transform.is_identity:
        raise RasterError(f"{src.name}: no CRS or geotransform: not a georeferenced raster")
    crs, t = _crs_name(src.crs), src.transform
    geo = RasterGeo(crs, tuple(float(v) for v in t[:6]), src.width, src.height, 1.0, {})
    w, h = src.width, src.height
    lon, lat = geo.pixel_to_wgs84([w / 2, w / 2 + 1, w / 2], [h / 2, h / 2, h / 2 + 1])
    east, north = transformer(WGS84, utm_crs(float(lon[0]), float(lat[0]))).transform(lon, lat)
    gsd = (math.hypot(east[1] - east[0], north[1] - north[0]) + math.hypot(east[2] - east[0], north[2] - north[0])) / 2
    if not (math.isfinite(gsd) and gsd > 0):
        raise RasterError(f"{src.name}: the geotransform gives no usable ground scale")
    lons, lats = geo.pixel_to_wgs84([0, w, w, 0, 0], [0, 0, h, h, 0])
    ring = [[round(float(x), 8), round(float(y), 8)] for x, y in zip(lons, lats)]
    return RasterGeo(crs, geo.transform, w, h, gsd, {"type": "Polygon", "coordinates": [ring]})


def read_georeference(path: str | Path) -> RasterGeo:
    try:
        with gdal_env(), rasterio.open(path) as src:
            return georeference_of(src)
    except RasterioError as exc:
        raise RasterError(f"{path}: unreadable raster ({exc})") from exc


def raster_georef(data: bytes) -> dict | None:
    """The georeference record of an uploaded GeoTIFF (``media.georef``, the shape of
    :func:`app.geo.footprint.georeference`'s with ``kind: "raster"``: every number from the geotransform); None
    when ``data`` is not a georeferenced raster."""
    try:
        with gdal_env(), rasterio.MemoryFile(data) as mem, mem.open() as src:
            if src.crs is None or src.transform.is_identity:
                return None
            geo = georeference_of(src)
    except (RasterioError, RasterError, OSError):
        return None
    return georef_record(geo)


def georef_record(geo: RasterGeo) -> dict:
    """``media.georef`` of a georeferenced raster (:func:`raster_georef`; an orthomosaic's at upload)."""
    a, b, c, d, e, f = geo.transform
    corners = [[a * x + b * y + c, d * x + e * y + f] for x, y in ((0, 0), (geo.width, 0), (geo.width, geo.height),
                                                                    (0, geo.height), (0, 0))]
    centre = geo.pixel_to_wgs84([geo.width / 2], [geo.height / 2])
    return {"kind": "raster", "status": "known", "footprint": geo.footprint,
            "footprint_metric": {"crs": geo.crs, "coordinates": [corners]}, "gsd_cm": round(geo.gsd_m * 100, 4),
            "centre": [round(float(centre[0][0]), 8), round(float(centre[1][0]), 8)], "nadir": True,
            "values": {"crs": geo.crs, "transform": list(geo.transform), "yaw_deg": None},
            "sources": {"footprint": "geotransform", "gsd_cm": "geotransform"}, "unknown": [],
            "notes": ["an orthomosaic: footprint and GSD from its geotransform"], "tags": None}


def check_orthomosaic(path: str | Path, name: str, max_pixels: int) -> RasterGeo:
    """The georeference of the orthomosaic at ``path`` (the client's file ``name``), after checking what the
    window-by-window run needs: a CRS and geotransform giving a ground scale, 8-bit samples, 1 (grey), 3 (RGB) or
    4 (RGBA) bands, at most ``max_pixels``; :class:`RasterError` naming the file and what is wrong otherwise."""
    try:
        with gdal_env(), rasterio.open(path) as src:
            if src.width * src.height > max_pixels:
                raise RasterError(f"{name}: {src.width}x{src.height} is {src.width * src.height / 1e6:.1f} Mpx, "
                                  f"over the orthomosaic limit of {max_pixels / 1e6:.1f} Mpx")
            if src.count not in (1, 3, 4):
                raise RasterError(f"{name}: {src.count} bands; an orthomosaic has 1 (grey), 3 (RGB) or 4 (RGBA)")
            if any(dt != "uint8" for dt in src.dtypes):
                raise RasterError(f"{name}: {src.dtypes[0]} samples; an 8-bit orthomosaic is expected")
            try:
                return georeference_of(src)
            except RasterError as exc:
                raise RasterError(f"{name}: {str(exc).split(': ', 1)[-1]}") from None
    except RasterioError as exc:
        raise RasterError(f"{name}: not a readable GeoTIFF ({exc})") from exc


def is_tiled_with_overviews(path: str | Path) -> bool:
    """Whether the raster at ``path`` is internally tiled with overviews (served as it is, else copied to a COG)."""
    with gdal_env(), rasterio.open(path) as src:
        return bool(src.block_shapes and src.block_shapes[0][1] < src.width and src.overviews(1))


def image_cog(src_path: Path, out: Path) -> None:
    """A Cloud-Optimized GeoTIFF copy of the orthomosaic at ``src_path`` (DEFLATE, internal tiles and overviews),
    written by GDAL block by block and moved to ``out`` (atomic)."""
    tmp = out.with_name(out.name + ".part.tif")
    try:
        profile = dict(cog_profiles.get("deflate"), zlevel=ZLEVEL)
        cog_translate(src_path, tmp, profile, overview_resampling="average", quiet=True, in_memory=False,
                      config={"GDAL_CACHEMAX": GDAL_CACHE_MB, "GDAL_NUM_THREADS": 1})
        os.replace(tmp, out)
    finally:
        tmp.unlink(missing_ok=True)


def windows(width: int, height: int, size: int, margin: int):
    """(core, read) window pairs covering the raster: ``core`` tiles of ``size`` px, ``read`` the core grown by
    ``margin`` px of context on each side (clipped to the raster)."""
    for y in range(0, height, size):
        for x in range(0, width, size):
            core = Window(x, y, min(size, width - x), min(size, height - y))
            x0, y0 = max(0, x - margin), max(0, y - margin)
            x1, y1 = min(width, x + core.width + margin), min(height, y + core.height + margin)
            yield core, Window(x0, y0, x1 - x0, y1 - y0)


class CogWriter:
    """One single-band uint8 output with a reference raster's CRS, transform and size, written window by window
    and finished as a COG (``colormap``: optional palette {value: (r, g, b)}); open it inside :func:`gdal_env`.

    The windows go into an uncompressed tiled temporary GeoTIFF beside the output (the size of the one
    :func:`rio_cogeo.cogeo.cog_translate` writes for it, so no more disk than that needs); :meth:`finish` builds
    its overviews once (nearest, halving down to a tile, as ``cog_translate`` does) and GDAL copies it with them
    into the DEFLATE COG, compressing every tile once. The same file as ``cog_translate`` of a deflated temporary
    (the pixels, overviews, tags and layout: tests/geo/test_geo_ortho_exact.py), without its second compressed
    copy, its uncompressed copy read back through a warped VRT, and the decompressing in between.

    With ``overview_ranks`` (a (256,) rank of each value; a level map's: :data:`app.risk.severity.SEVERITY`) each
    overview is then rewritten in place from the level below it with :func:`worst_halve`, :data:`STRIP_CELLS`
    cells at a time, so every overview cell holds the highest-ranked value of the full-resolution cells it covers
    (the overview's size is GDAL's ceil of the halving: an odd edge's cells are covered too), and the COG is
    tagged :data:`WORST_OVERVIEWS`; the full-resolution pixels are the same either way.
    """

    def __init__(self, path: Path, like: RasterGeo, nodata: int | None = None, colormap: dict | None = None,
                 description: str = "", overview_ranks: np.ndarray | None = None):
        self.path, self.colormap, self.ranks = Path(path), colormap, overview_ranks
        self.tmp = self.path.with_name(self.path.name + ".part.tif")
        self.dst = rasterio.open(
            self.tmp, "w", driver="GTiff", width=like.width, height=like.height, count=1, dtype="uint8",
            crs=like.crs, transform=rasterio.Affine(*like.transform), nodata=nodata, tiled=True, blockxsize=BLOCK,
            blockysize=BLOCK, BIGTIFF="IF_SAFER")
        if description:
            self.dst.set_band_description(1, description)

    def write(self, window: Window, array: np.ndarray) -> None:
        self.dst.write(array, 1, window=window)

    def finish(self) -> None:
        """Build the temporary file's overviews, copy it into the COG at ``path`` (atomic replace), remove it."""
        out = self.path.with_name(self.path.name + ".tmp")
        try:
            if self.colormap:
                self.dst.write_colormap(1, self.colormap)
            levels = get_maximum_overview_level(self.dst.width, self.dst.height, minsize=BLOCK)
            self.dst.build_overviews([2 ** j for j in range(1, levels + 1)], Resampling.nearest)
            self.dst.update_tags(OVERVIEW_RESAMPLING="NEAREST" if self.ranks is None else WORST_OVERVIEWS)
            self.dst.close()
            if self.ranks is not None:
                self._worst_overviews(levels)
            copy(self.tmp, out, copy_src_overviews=True, **dict(cog_profiles.get("deflate"), zlevel=ZLEVEL))
            os.replace(out, self.path)
        finally:
            self.abort()
            out.unlink(missing_ok=True)

    def _worst_overviews(self, levels: int) -> None:
        """Rewrite the temporary file's ``levels`` overviews, finest first, each from the level below it (class
        docstring), in strips of whole rows (tile rows where a strip holds more than one)."""
        for k in range(levels):
            with (rasterio.open(self.tmp, overview_level=k - 1) if k else rasterio.open(self.tmp)) as below, \
                    rasterio.open(self.tmp, "r+", overview_level=k) as level:
                rows = max(1, STRIP_CELLS // (2 * below.width))
                rows -= rows % BLOCK if rows > BLOCK else 0
                for row in range(0, level.height, rows):
                    n = min(rows, level.height - row)
                    part = below.read(1, window=Window(0, 2 * row, below.width, min(2 * n, below.height - 2 * row)))
                    level.write(worst_halve(part, self.ranks), 1, window=Window(0, row, level.width, n))

    def abort(self) -> None:
        if not self.dst.closed:
            self.dst.close()
        self.tmp.unlink(missing_ok=True)
