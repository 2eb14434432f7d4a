"""The operational volume (flight geography and ground risk buffer, SORA): a polygon an analyst uploads as
GeoJSON or KML, and which share of it a flight's photo footprints (and orthomosaics' seen ground) cover.

:func:`parse_volume` accepts a GeoJSON Polygon / MultiPolygon geometry, Feature or FeatureCollection (their
polygons together) or a KML document (its ``Polygon`` elements, holes included); anything else, a ring outside
longitude/latitude, or a self-intersecting polygon is refused with a :class:`VolumeError` that says why.
:func:`coverage` measures areas in the UTM zone of the volume's centre; :func:`pixel_mask` lays the volume on a
photo's pixel grid (which of its pixels lie inside) and :func:`contains` tells which points lie inside;
:func:`seen_extent` is the ground an orthomosaic's run saw (its risk COG's known cells, from an overview) and
:func:`block_shares_inside` the share of each block of its people grid's seen cells inside the volume.
"""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from pathlib import Path

import cv2
import numpy as np
import rasterio
from rasterio.features import rasterize, shapes
from rasterio.transform import Affine
from rasterio.windows import Window
from shapely import make_valid
from shapely.affinity import affine_transform
from shapely.geometry import MultiPolygon, Point, Polygon, box, mapping, shape
from shapely.ops import transform, unary_union
from shapely.prepared import prep
from shapely.validation import explain_validity

from app.errors import DomainError
from app.geo.footprint import WGS84, transformer, utm_crs
from app.geo.overviews import read_level
from app.geo.raster import gdal_env
from app.ml.processing import fit_longest
from app.risk.taxonomy import IGNORE_INDEX

MAX_BYTES = 5 * 1024 * 1024
MAX_VERTICES = 100_000


class VolumeError(DomainError, ValueError):
    """An operational volume that cannot be used; the message says why."""


def _local(tag: str) -> str:
    return tag.rsplit("}", 1)[-1]


def _ring(text: str | None) -> list[tuple[float, float]]:
    points = []
    for item in (text or "").split():
        parts = item.split(",")
        try:
            points.append((float(parts[0]), float(parts[1])))
        except (ValueError, IndexError):
            raise VolumeError(f"KML coordinates {item!r} are not lon,lat[,alt]") from None
    return points


def _kml_polygons(data: bytes) -> list[Polygon]:
    try:
        root = ET.fromstring(data)
    except ET.ParseError as exc:
        raise VolumeError(f"neither GeoJSON nor well-formed KML ({exc})") from None
    polygons = []
    for poly in (el for el in root.iter() if _local(el.tag) == "Polygon"):
        outer, holes = None, []
        for boundary in poly:
            rings = [_ring(c.text) for c in boundary.iter() if _local(c.tag) == "coordinates"]
            if _local(boundary.tag) == "outerBoundaryIs" and rings:
                outer = rings[0]
            elif _local(boundary.tag) == "innerBoundaryIs":
                holes += rings
        if outer is None:
            raise VolumeError("a KML Polygon has no outerBoundaryIs coordinates")
        polygons.append(Polygon(outer, holes))
    return polygons


def _geojson_polygons(obj) -> list:
    if not isinstance(obj, dict):
        return []
    kind = obj.get("type")
    if kind == "FeatureCollection":
        return [p for f in obj.get("features") or [] for p in _geojson_polygons(f)]
    if kind == "Feature":
        return _geojson_polygons(obj.get("geometry"))
    if kind in ("Polygon", "MultiPolygon"):
        try:
            return [shape(obj)]
        except (ValueError, TypeError, IndexError, AttributeError) as exc:
            raise VolumeError(f"a GeoJSON {kind} with unusable coordinates ({exc})") from None
    return []


def parse_volume(data: bytes) -> dict:
    """The volume in ``data`` (GeoJSON or KML bytes) as a GeoJSON Polygon or MultiPolygon in EPSG:4326."""
    if len(data) > MAX_BYTES:
        raise VolumeError(f"larger than {MAX_BYTES // (1024 * 1024)} MB")
    text = data.lstrip()
    if text[:1] == b"{":
        try:
            polygons = _geojson_polygons(json.loads(text))
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise VolumeError(f"not JSON ({exc})") from None
    else:
        polygons = _kml_polygons(data)
    if not polygons:
        raise VolumeError("no polygon found (a GeoJSON Polygon/MultiPolygon or a KML Polygon is expected)")
    geom = unary_union(polygons)
    count = sum(len(p.exterior.coords) + sum(len(r.coords) for r in p.interiors) for p in _parts(geom))
    if count > MAX_VERTICES:
        raise VolumeError(f"{count} vertices, more than {MAX_VERTICES}")
    minx, miny, maxx, maxy = geom.bounds
    if not (-180 <= minx <= maxx <= 180 and -90 <= miny <= maxy <= 90):
        raise VolumeError(f"coordinates outside longitude/latitude ({geom.bounds}): EPSG:4326 is expected")
    for p in polygons:
        if not p.is_valid:
            raise VolumeError(f"not a valid polygon: {explain_validity(p)}")
    if geom.is_empty or geom.area == 0:
        raise VolumeError("the polygon has no area")
    return mapping(geom)


def _parts(geom) -> list[Polygon]:
    return list(geom.geoms) if isinstance(geom, MultiPolygon) else [geom] if isinstance(geom, Polygon) else []


def coverage(volume: dict, footprints: list[dict], points: list[tuple[float, float]] = ()) -> dict:
    """Areas (m², in the UTM zone of the volume's centre) of the volume, of the part the ``footprints``
    (GeoJSON polygons, EPSG:4326) cover, the covered share, the part not seen (GeoJSON, EPSG:4326) and how many
    ``points`` (lon, lat: landing zones) lie inside."""
    vol = make_valid(shape(volume))
    c = vol.centroid
    crs = utm_crs(c.x, c.y)
    to_m, to_deg = transformer(WGS84, crs).transform, transformer(crs, WGS84).transform
    vol_m = transform(to_m, vol)
    seen_m = unary_union([transform(to_m, shape(f)) for f in footprints]).intersection(vol_m) if footprints \
        else Polygon()
    unseen = vol_m.difference(seen_m)
    return {"crs": crs, "area_m2": round(vol_m.area, 1), "covered_m2": round(seen_m.area, 1),
            "covered_share": round(seen_m.area / vol_m.area, 6) if vol_m.area else 0.0,
            "not_seen": mapping(transform(to_deg, unseen)) if not unseen.is_empty else None,
            "points_inside": sum(contains(volume, points))}


def contains(volume: dict, points) -> list[bool]:
    """Whether each (lon, lat) point lies inside the volume."""
    vol = make_valid(shape(volume))
    return [bool(vol.contains(Point(p))) for p in points]


def pixel_mask(volume: dict, georef: dict, shape_hw: tuple[int, int]) -> np.ndarray:
    """Which cells of a ``shape_hw`` (H, W) grid over a photo (its pixels or a coarser grid) lie inside the volume
    (bool; a cell is inside when its centre is): the volume is taken into the CRS of the photo's footprint, whose
    corners map the image affinely (as :func:`app.geo.footprint.pixel_to_wgs84`), and rasterised there."""
    h, w = shape_hw
    ring = np.asarray(georef["footprint_metric"]["coordinates"][0], float)
    tl, tr, bl = ring[0], ring[1], ring[3]
    across, down = (tr - tl) / w, (bl - tl) / h  # one cell of the grid along x and along y, in the CRS
    grid = Affine(across[0], down[0], tl[0], across[1], down[1], tl[1])
    vol = transform(transformer(WGS84, georef["footprint_metric"]["crs"]).transform, make_valid(shape(volume)))
    if vol.is_empty:
        return np.zeros((h, w), bool)
    return rasterize([(vol, 1)], out_shape=(h, w), transform=grid, fill=0, dtype="uint8").astype(bool)


SEEN_EXTENT_PX = 1024
"""The longest side of the overview :func:`seen_extent` reads."""


def seen_extent(risk_cog: Path, geotransform: tuple[float, ...], crs: str, width: int, height: int) -> dict:
    """The ground an orthomosaic's run saw, as a GeoJSON (Multi)Polygon in EPSG:4326: the cells of its risk COG
    (``geotransform``, ``crs``, ``width`` x ``height``) that hold a level (not 255: outside the mosaic), read from
    its overview of at most :data:`SEEN_EXTENT_PX` px on the long side and **shrunk by one of that overview's
    cells** wherever it borders unknown ground inside the raster (an overview cell holds a level where any cell it
    covers does, or for a run before worst-level overviews where its sampled cell does: either way its edge is known
    to a cell, so the extent claims no unseen ground along it; a hole smaller than a cell is not seen as one; the
    raster's own edges are exact and kept).
    Also ``cell_m``, the overview's cell along x in the raster's units (metres for a projected CRS)."""
    w, h = fit_longest(width, height, min(SEEN_EXTENT_PX, max(width, height)))
    (values,), _ = read_level(risk_cog, w, h, (1,))
    lh, lw = values.shape
    known = (values != IGNORE_INDEX).astype(np.uint8)
    known = cv2.erode(known, np.ones((3, 3), np.uint8), borderType=cv2.BORDER_CONSTANT, borderValue=1)
    level = Affine(*geotransform[:6]) * Affine.scale(width / lw, height / lh)
    parts = [shape(g) for g, v in shapes(known, mask=known.astype(bool), transform=level) if v == 1]
    to_deg = transformer(crs, WGS84).transform
    seen = transform(to_deg, unary_union(parts)) if parts else Polygon()
    return {"geometry": mapping(seen) if not seen.is_empty else None, "cell_m": abs(level.a), "overview": f"{lw}x{lh}"}


def block_shares_inside(volume: dict, risk_cog: Path, geotransform: tuple[float, ...], crs: str, block: int,
                        rows: int, cols: int) -> np.ndarray:
    """(rows, cols) float64: the share of each ``block`` x ``block`` px block of an orthomosaic (its risk COG's
    grid: ``geotransform``, ``crs``) whose seen cells (a level, not 255) lie inside the volume, a cell being inside
    when its centre is (as :func:`pixel_mask`). The volume is taken into the raster's CRS (its vertices) and its
    pixels; a block it holds whole is 1 and one it misses 0 without reading anything; a block its edge crosses is
    counted exactly, at full resolution: its COG window read and the volume rasterised on it (0 where the block
    has no seen cell)."""
    vol = transform(transformer(WGS84, crs).transform, make_valid(shape(volume)))
    inv = ~Affine(*geotransform[:6])
    vol_px = affine_transform(vol, [inv.a, inv.b, inv.d, inv.e, inv.xoff, inv.yoff])
    shares = np.zeros((rows, cols))
    if vol_px.is_empty:
        return shares
    whole = prep(vol_px)
    with gdal_env(), rasterio.open(risk_cog) as src:
        for i in range(rows):
            for j in range(cols):
                y0, x0 = i * block, j * block
                y1, x1 = min(y0 + block, src.height), min(x0 + block, src.width)
                cell = box(x0, y0, x1, y1)
                if whole.contains(cell):
                    shares[i, j] = 1.0
                elif whole.intersects(cell):
                    seen = src.read(1, window=Window(x0, y0, x1 - x0, y1 - y0)) != IGNORE_INDEX
                    inside = rasterize([(vol_px, 1)], out_shape=seen.shape, transform=Affine.translation(x0, y0),
                                       fill=0, dtype="uint8").astype(bool)
                    n = np.count_nonzero(seen)
                    shares[i, j] = np.count_nonzero(seen & inside) / n if n else 0.0
    return shares
