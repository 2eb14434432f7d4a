"""Geotags of a photo: GPS position (EXIF), DJI's XMP packet (relative altitude, gimbal and flight yaw and
pitch), the camera model and focal lengths; every value with the tag it came from, every broken tag said.

:func:`read_geotags` never raises on a hostile file: what cannot be read is left out of ``values`` and
explained in ``problems``. The EXIF fields :func:`app.imaging.read_exif` already reads (focal length,
GPS altitude) come from there.
"""

from __future__ import annotations

import io
import math
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field

from PIL import ExifTags, Image

from app.imaging import read_exif

XMP_FIELDS = {
    "RelativeAltitude": "relative_altitude_m",
    "AbsoluteAltitude": "absolute_altitude_m",
    "GimbalYawDegree": "gimbal_yaw_deg",
    "GimbalPitchDegree": "gimbal_pitch_deg",
    "GimbalRollDegree": "gimbal_roll_deg",
    "FlightYawDegree": "flight_yaw_deg",
}
"""XMP property (local name, any namespace: DJI writes ``drone-dji:``) -> value name."""
_XMP_START, _XMP_END = b"<x:xmpmeta", b"</x:xmpmeta>"
_MODEL, _FOCAL, _FOCAL_35 = 0x0110, 0x920A, 0xA405
_GPS_LAT_REF, _GPS_LAT, _GPS_LON_REF, _GPS_LON = 1, 2, 3, 4


@dataclass
class GeoTags:
    """What a photo says about where it was taken: ``values`` (name -> number or text), ``sources`` (name ->
    the tag it came from), ``problems`` (tags that were present but unusable)."""

    values: dict = field(default_factory=dict)
    sources: dict = field(default_factory=dict)
    problems: list[str] = field(default_factory=list)

    def put(self, name: str, value, source: str) -> None:
        self.values[name], self.sources[name] = value, source

    def to_dict(self) -> dict:
        return {"values": dict(self.values), "sources": dict(self.sources), "problems": list(self.problems)}

    @classmethod
    def from_dict(cls, data: dict | None) -> GeoTags:
        data = data or {}
        return cls(dict(data.get("values", {})), dict(data.get("sources", {})), list(data.get("problems", [])))


def _number(value) -> float | None:
    try:
        v = float(value)
    except (TypeError, ValueError, ZeroDivisionError):
        return None
    return v if math.isfinite(v) else None


def _text(value) -> str:
    return (value.decode("latin-1") if isinstance(value, bytes) else str(value)).strip("\x00 ")


def _degrees(dms, ref, limit: float, negative: str) -> float | None:
    """EXIF (degrees, minutes, seconds) and its N/S or E/W reference as signed decimal degrees; None if broken."""
    try:
        parts = [_number(p) for p in dms]
    except TypeError:
        return None
    if len(parts) != 3 or any(p is None or p < 0 for p in parts):
        return None
    deg = parts[0] + parts[1] / 60 + parts[2] / 3600
    if deg > limit:
        return None
    return -deg if _text(ref or "").upper() == negative else deg


def _gps(exif: Image.Exif, tags: GeoTags) -> None:
    gps = exif.get_ifd(ExifTags.IFD.GPSInfo)
    for name, tag, ref, limit, negative in (("latitude", _GPS_LAT, _GPS_LAT_REF, 90.0, "S"),
                                            ("longitude", _GPS_LON, _GPS_LON_REF, 180.0, "W")):
        if tag not in gps:
            continue
        value = _degrees(gps[tag], gps.get(ref), limit, negative)
        tag_name = ExifTags.GPSTAGS[tag]
        if value is None:
            tags.problems.append(f"EXIF {tag_name} {gps[tag]!r} is not a valid angle: position unknown")
        else:
            tags.put(name, value, f"exif {tag_name}")
    if ("latitude" in tags.values) != ("longitude" in tags.values):  # half a position is no position
        tags.values.pop("latitude", None), tags.values.pop("longitude", None)
        tags.sources.pop("latitude", None), tags.sources.pop("longitude", None)
        tags.problems.append("EXIF GPS has only one of latitude and longitude: position unknown")


def _exif(data: bytes, tags: GeoTags) -> None:
    try:
        exif = Image.open(io.BytesIO(data)).getexif()
        _gps(exif, tags)
        model = exif.get(_MODEL)
        if model:
            tags.put("model", _text(model), "exif Model")
        ifd = exif.get_ifd(ExifTags.IFD.Exif)
        f35 = _number(ifd.get(_FOCAL_35))
        if f35 and f35 > 0:
            tags.put("focal_length_35mm", f35, "exif FocalLengthIn35mmFilm")
        focal = ifd.get(_FOCAL)
    except Exception as exc:  # Pillow raises many kinds on broken EXIF
        tags.problems.append(f"EXIF unreadable ({type(exc).__name__}: {exc})")
        focal = None
    basic = read_exif(data)
    if basic.get("focal_length_mm", 0) > 0:
        tags.put("focal_length_mm", float(basic["focal_length_mm"]), "exif FocalLength")
    elif focal is not None:
        tags.problems.append(f"EXIF FocalLength {focal!r} is not a positive number: focal length unknown")
    if _number(basic.get("altitude_m")) is not None:
        tags.put("gps_altitude_m", float(basic["altitude_m"]), "exif GPSAltitude (above sea level)")


def xmp_packet(data: bytes) -> bytes | None:
    """The first ``<x:xmpmeta>...</x:xmpmeta>`` packet in a file's bytes, or None."""
    start = data.find(_XMP_START)
    end = data.find(_XMP_END, start) if start >= 0 else -1
    return data[start: end + len(_XMP_END)] if end >= 0 else None


def _xmp(data: bytes, tags: GeoTags) -> None:
    packet = xmp_packet(data)
    if packet is None:
        return
    try:
        root = ET.fromstring(packet)
    except ET.ParseError as exc:
        tags.problems.append(f"XMP packet is not well-formed XML ({exc}): its values are unknown")
        return
    found: dict[str, str] = {}
    for el in root.iter():
        for key, value in el.attrib.items():
            found.setdefault(re.sub(r"^\{.*\}", "", key), value)
        local = re.sub(r"^\{.*\}", "", el.tag)
        if local in XMP_FIELDS and el.text and el.text.strip():
            found.setdefault(local, el.text.strip())
    for prop, name in XMP_FIELDS.items():
        if prop not in found:
            continue
        value = _number(found[prop])
        if value is None:
            tags.problems.append(f"XMP {prop} {found[prop]!r} is not a number")
        else:
            tags.put(name, value, f"xmp {prop}")


def read_geotags(data: bytes) -> GeoTags:
    """The geotags of a JPEG/PNG/TIFF file's bytes (see the module docstring)."""
    tags = GeoTags()
    _exif(data, tags)
    _xmp(data, tags)
    return tags
