"""The ground footprint of a nadir photo and its GSD, with where every number came from.

For a camera looking straight down from ``altitude`` metres above the ground, the image covers
``gsd * width`` by ``gsd * height`` metres around the point below the camera, with::

    gsd [m/px] = altitude * sensor_width_mm / (focal_length_mm * long_side_px)   (app.risk.scale.ground_scale)

``yaw`` is the compass heading of the image's top edge (degrees clockwise from north, as DJI's
``GimbalYawDegree``). A corner at ``(x, y)`` metres from the image centre (x to the image's right, y to its
top) lies at east ``x cos(yaw) + y sin(yaw)``, north ``-x sin(yaw) + y cos(yaw)`` of the camera. Corners are
placed in the UTM zone of the camera position (a metric CRS) and converted to EPSG:4326.

:func:`georeference` resolves each input from the flight's fields, the photo's tags and the camera table, in
that order; what is missing stays ``None`` and is listed in ``unknown``; a gimbal pitch more than
:data:`NADIR_TOLERANCE_DEG` from straight down gives no footprint (the rectangle would be wrong), said in
``notes``.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
from pyproj import CRS, Transformer

from app.geo.cameras import sensor_width
from app.geo.metadata import GeoTags
from app.risk.scale import ground_scale

NADIR_PITCH_DEG = -90.0
"""DJI's gimbal pitch of a camera looking straight down."""
NADIR_TOLERANCE_DEG = 10.0
"""Largest gimbal tilt from nadir for which the nadir rectangle is drawn."""
WGS84 = "EPSG:4326"


def utm_crs(lon: float, lat: float) -> str:
    """The WGS 84 / UTM zone of a position, e.g. ``EPSG:32633``."""
    zone = min(int((lon + 180) // 6) + 1, 60)
    return f"EPSG:{(32600 if lat >= 0 else 32700) + zone}"


@lru_cache(maxsize=64)
def transformer(src: str, dst: str) -> Transformer:
    """A cached pyproj transformer, x/y in (east, north) and (lon, lat) order."""
    return Transformer.from_crs(CRS.from_user_input(src), CRS.from_user_input(dst), always_xy=True)


def nadir_corners(gsd_m: float, width_px: int, height_px: int, yaw_deg: float) -> np.ndarray:
    """(4, 2) east/north offsets in metres of the image's top-left, top-right, bottom-right, bottom-left
    corners from the point below the camera."""
    hw, hh = gsd_m * width_px / 2, gsd_m * height_px / 2
    local = np.array([[-hw, hh], [hw, hh], [hw, -hh], [-hw, -hh]])
    y = math.radians(yaw_deg)
    c, s = math.cos(y), math.sin(y)
    return np.stack([local[:, 0] * c + local[:, 1] * s, -local[:, 0] * s + local[:, 1] * c], axis=1)


def _ring(points) -> list[list[float]]:
    ring = [[round(float(x), 8), round(float(y), 8)] for x, y in points]
    return ring + [ring[0]]


def footprint_polygons(lon: float, lat: float, corners_m: np.ndarray) -> tuple[dict, dict]:
    """(GeoJSON Polygon in EPSG:4326, ``{"crs", "coordinates"}`` in the position's UTM zone) of corner offsets."""
    crs = utm_crs(lon, lat)
    e0, n0 = transformer(WGS84, crs).transform(lon, lat)
    east, north = e0 + corners_m[:, 0], n0 + corners_m[:, 1]
    lons, lats = transformer(crs, WGS84).transform(east, north)
    metric = [[round(float(e), 3), round(float(n), 3)] for e, n in zip(east, north)]
    return ({"type": "Polygon", "coordinates": [_ring(zip(lons, lats))]},
            {"crs": crs, "coordinates": [metric + [metric[0]]]})


def _first(*candidates):
    """The first (value, source) whose value is not None, else (None, None)."""
    return next(((v, s) for v, s in candidates if v is not None), (None, None))


def georeference(tags: GeoTags, flight: dict, width_px: int, height_px: int) -> dict:
    """Footprint, GSD and provenance of one photo of ``width_px`` x ``height_px`` (see the module docstring).

    ``flight`` may hold ``altitude_agl_m``, ``focal_length_mm`` and ``sensor_width_mm`` (the flight's fields,
    which override the photo's tags)."""
    tv, ts = tags.values, tags.sources
    values: dict = {}
    sources: dict = {}
    notes = list(tags.problems)

    def put(name, value_source):
        values[name], sources[name] = value_source

    put("latitude", (tv.get("latitude"), ts.get("latitude")))
    put("longitude", (tv.get("longitude"), ts.get("longitude")))
    put("altitude_agl_m", _first((flight.get("altitude_agl_m"), "flight altitude (height above ground)"),
                                 (tv.get("relative_altitude_m"), f"{ts.get('relative_altitude_m')} (above take-off)")))
    if values["altitude_agl_m"] is None and tv.get("gps_altitude_m") is not None:
        notes.append("EXIF GPS altitude is above sea level, not above the ground: not used; enter the flight's "
                     "altitude")
    put("focal_length_mm", _first((flight.get("focal_length_mm"), "flight focal length"),
                                  (tv.get("focal_length_mm"), ts.get("focal_length_mm"))))
    table = sensor_width(tv.get("model"))
    f35, focal = tv.get("focal_length_35mm"), values["focal_length_mm"]
    put("sensor_width_mm", _first(
        (flight.get("sensor_width_mm"), "flight sensor width"),
        (table[0] if table else None, f"camera table ({table[1]})" if table else None),
        (36.0 * focal / f35 if focal and f35 else None, "exif FocalLengthIn35mmFilm (36 mm x focal / 35 mm focal)")))
    put("yaw_deg", _first((tv.get("gimbal_yaw_deg"), ts.get("gimbal_yaw_deg")),
                          (tv.get("flight_yaw_deg"), f"{ts.get('flight_yaw_deg')} (the aircraft's, not the gimbal's)")))
    put("pitch_deg", (tv.get("gimbal_pitch_deg"), ts.get("gimbal_pitch_deg")))
    unknown = [k for k, v in values.items() if v is None]
    out = {"values": values, "sources": {k: s for k, s in sources.items() if values[k] is not None},
           "unknown": unknown, "notes": notes, "gsd_cm": None, "centre": None, "footprint": None,
           "footprint_metric": None, "nadir": None, "tags": tags.to_dict()}
    if values["latitude"] is not None:
        out["centre"] = [values["longitude"], values["latitude"]]
    scale = None
    if None not in (values["altitude_agl_m"], focal, values["sensor_width_mm"]):
        try:
            scale = ground_scale(values["altitude_agl_m"], focal, values["sensor_width_mm"], max(width_px, height_px))
            out["gsd_cm"] = round(scale.metres_per_pixel * 100, 4)
        except ValueError as exc:
            notes.append(f"no ground scale: {exc}")
    pitch = values["pitch_deg"]
    if pitch is None:
        notes.append("gimbal pitch unknown: the camera is assumed to look straight down")
    else:
        out["nadir"] = abs(pitch - NADIR_PITCH_DEG) <= NADIR_TOLERANCE_DEG
    if out["nadir"] is False:
        notes.append(f"gimbal pitch {pitch:g} deg is {abs(pitch - NADIR_PITCH_DEG):.0f} deg from straight down "
                     f"(more than {NADIR_TOLERANCE_DEG:g}): not a nadir photo, no footprint drawn")
    elif scale is not None and out["centre"] is not None:
        yaw = values["yaw_deg"]
        if yaw is None:
            notes.append("yaw unknown: the footprint is drawn with the image's top to the north")
        corners = nadir_corners(scale.metres_per_pixel, width_px, height_px, yaw or 0.0)
        out["footprint"], out["footprint_metric"] = footprint_polygons(values["longitude"], values["latitude"],
                                                                       corners)
    out["status"] = "known" if out["footprint"] else ("partial" if out["centre"] or out["gsd_cm"] else "unknown")
    return out


def pixel_to_wgs84(georef: dict, width_px: int, height_px: int, xs, ys) -> tuple[np.ndarray, np.ndarray]:
    """(lon, lat) of image pixel positions (column, row) inside a :func:`georeference` footprint: the nadir
    rectangle maps pixels to its metric corners affinely (top-left + x/W along the top + y/H down the left)."""
    ring = np.asarray(georef["footprint_metric"]["coordinates"][0], float)
    tl, tr, bl = ring[0], ring[1], ring[3]
    u, v = np.asarray(xs, float)[:, None] / width_px, np.asarray(ys, float)[:, None] / height_px
    pts = tl + u * (tr - tl) + v * (bl - tl)
    return transformer(georef["footprint_metric"]["crs"], WGS84).transform(pts[:, 0], pts[:, 1])
