"""Sensor widths (mm, the long side) of common drone cameras, by the EXIF ``Model`` they write.

A camera's EXIF carries the lens focal length but rarely the sensor size; the ground footprint and GSD need
both. These are the makers' published sensor formats (nominal: 1" = 13.2 mm, 1/2.3" = 6.17 mm, 4/3" = 17.3 mm,
full frame = 35.9 mm); a flight's ``sensor_width_mm`` field overrides the table.
"""

from __future__ import annotations

SENSOR_WIDTH_MM: dict[str, tuple[str, float]] = {
    "FC6310": ("DJI Phantom 4 Pro / Pro V2.0 (1\")", 13.2),
    "FC6310R": ("DJI Phantom 4 RTK (1\")", 13.2),
    "FC6310S": ("DJI Phantom 4 Pro V2.0 (1\")", 13.2),
    "FC330": ("DJI Phantom 4 (1/2.3\")", 6.17),
    "FC300X": ("DJI Phantom 3 Professional (1/2.3\")", 6.17),
    "FC220": ("DJI Mavic Pro (1/2.3\")", 6.17),
    "L1D-20C": ("DJI Mavic 2 Pro, Hasselblad (1\")", 13.2),
    "FC2204": ("DJI Mavic 2 Zoom (1/2.3\")", 6.17),
    "FC3170": ("DJI Mavic Air 2 (1/2\")", 6.4),
    "FC7303": ("DJI Mini 2 (1/2.3\")", 6.17),
    "FC3582": ("DJI Mini 3 Pro (1/1.3\")", 9.6),
    "L2D-20C": ("DJI Mavic 3, Hasselblad (4/3\")", 17.3),
    "M3E": ("DJI Mavic 3 Enterprise (4/3\")", 17.3),
    "FC6520": ("DJI Zenmuse X5S (4/3\")", 17.3),
    "ZENMUSEP1": ("DJI Zenmuse P1 (full frame)", 35.9),
}


def sensor_width(model: str | None) -> tuple[float, str] | None:
    """(sensor width in mm, camera name) for an EXIF ``Model`` (case and spaces ignored); None when unknown."""
    if not model:
        return None
    hit = SENSOR_WIDTH_MM.get("".join(model.split()).upper())
    return None if hit is None else (hit[1], hit[0])
