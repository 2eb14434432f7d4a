"""Ground scale (metres per pixel) of a nadir image from flight altitude and camera geometry.

For a nadir (straight-down) pinhole camera, the ground sampling distance is::

    GSD [m/px] = altitude_m * sensor_width_mm / (focal_length_mm * image_width_px)

``altitude_m`` is the height above the ground (AGL), ``sensor_width_mm`` and ``image_width_px``
are measured along the *same* image axis (the sensor's long side for almost all cameras). The mm
units of sensor width and focal length cancel. Example: 30 m, 8.8 mm lens, 13.2 mm sensor,
6000 px wide image -> 30 * 13.2 / (8.8 * 6000) = 0.0075 m/px (0.75 cm/px).

Every metric figure derived from a scale should be shown with the scale used (see
:meth:`GroundScale.label` and :func:`format_distance`), because the scale is only as good as the
altitude and camera data behind it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

# Metadata keys understood by scale_from_metadata, best first.
_AGL_KEYS = ("altitude_agl_m", "relative_altitude_m", "altitude_m")
_WIDTH_KEYS = ("image_width_px", "width")
_HEIGHT_KEYS = ("image_height_px", "height")


def _positive(name: str, value: object) -> float:
    """``value`` as a positive finite float, or ValueError naming ``name``."""
    if isinstance(value, bool):
        raise ValueError(f"{name} must be a positive number, got {value!r}")
    try:
        v = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a positive number, got {value!r}") from None
    if not math.isfinite(v) or v <= 0:
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")
    return v


@dataclass(frozen=True)
class GroundScale:
    """Metres on the ground per image pixel, with where the figure came from (``exif``, ``flight``, ...)."""

    metres_per_pixel: float
    source: str = "manual"

    def __post_init__(self) -> None:
        object.__setattr__(self, "metres_per_pixel", _positive("metres_per_pixel", self.metres_per_pixel))
        if not isinstance(self.source, str) or not self.source.strip():
            raise ValueError(f"source must be a non-empty string, got {self.source!r}")

    def to_pixels(self, metres: float) -> float:
        return float(metres) / self.metres_per_pixel

    def to_metres(self, pixels: float) -> float:
        return float(pixels) * self.metres_per_pixel

    def label(self) -> str:
        """Human form, e.g. ``0.75 cm/px (exif)``."""
        return f"{self.metres_per_pixel * 100:.3g} cm/px ({self.source})"

    def to_dict(self) -> dict:
        return {"metres_per_pixel": self.metres_per_pixel, "source": self.source, "label": self.label()}


def ground_scale(altitude_m: float, focal_length_mm: float, sensor_width_mm: float, image_width_px: float,
                 source: str = "camera") -> GroundScale:
    """GSD = altitude_m * sensor_width_mm / (focal_length_mm * image_width_px), as a :class:`GroundScale`.

    Every argument must be a positive finite number; otherwise ValueError names the bad one.
    """
    alt = _positive("altitude_m", altitude_m)
    focal = _positive("focal_length_mm", focal_length_mm)
    sensor = _positive("sensor_width_mm", sensor_width_mm)
    width = _positive("image_width_px", image_width_px)
    return GroundScale(alt * sensor / (focal * width), source)


def _first(meta: Mapping, keys: tuple[str, ...]) -> tuple[str, object] | None:
    for k in keys:
        if meta.get(k) is not None:
            return k, meta[k]
    return None


def scale_from_metadata(exif: Mapping | None, flight: Mapping | None = None, *,
                        image_width_px: int | None = None, image_height_px: int | None = None,
                        strict: bool = False) -> GroundScale | None:
    """Ground scale from EXIF (:func:`app.imaging.read_exif`) and/or per-flight values; None when not enough.

    Keys (in either mapping; per-flight values override EXIF):

    * ``metres_per_pixel``: used as is when given (e.g. a surveyed scale entered per flight);
    * altitude above ground: ``altitude_agl_m``, ``relative_altitude_m`` or ``altitude_m`` (first present).
      Note: EXIF GPS altitude (``altitude_m`` from ``read_exif``) is usually above *sea level*; enter the
      flight's height above ground per flight to override it;
    * ``focal_length_mm``;
    * ``sensor_width_mm``, or else ``focal_length_35mm`` (35 mm-equivalent focal length), from which the
      sensor width is approximated as ``36 * focal_length_mm / focal_length_35mm`` (exact for 3:2 sensors);
    * ``image_width_px`` / ``width`` (and ``image_height_px`` / ``height``), or the keyword arguments.
      With both sides known the long side is used, since the sensor width is the long side
      (this keeps portrait images, rotated by their EXIF orientation, right).

    ``source`` is ``"flight"``, ``"exif"`` or ``"flight+exif"`` after where the values came from.
    Missing or unusable values give None, or ValueError with ``strict=True``.
    """
    exif = dict(exif or {})
    flight = dict(flight or {})
    used: set[str] = set()

    def take(keys: tuple[str, ...]) -> object | None:
        hit = _first(flight, keys) or _first(exif, keys)
        if hit is None:
            return None
        used.add("flight" if flight.get(hit[0]) is not None else "exif")
        return hit[1]

    def src() -> str:
        return "+".join(s for s in ("flight", "exif") if s in used)

    try:
        mpp = take(("metres_per_pixel",))
        if mpp is not None:
            return GroundScale(_positive("metres_per_pixel", mpp), src())
        alt, focal = take(_AGL_KEYS), take(("focal_length_mm",))
        sensor = take(("sensor_width_mm",))
        if sensor is None and focal is not None:
            f35 = take(("focal_length_35mm",))
            if f35 is not None:
                sensor = 36.0 * _positive("focal_length_mm", focal) / _positive("focal_length_35mm", f35)
        width = image_width_px if image_width_px is not None else take(_WIDTH_KEYS)
        height = image_height_px if image_height_px is not None else take(_HEIGHT_KEYS)
        missing = [n for n, v in (("altitude", alt), ("focal_length_mm", focal), ("sensor_width_mm", sensor),
                                  ("image_width_px", width)) if v is None]
        if missing:
            if strict:
                raise ValueError(f"cannot compute a ground scale: missing {', '.join(missing)}")
            return None
        w = _positive("image_width_px", width)
        if height is not None:
            w = max(w, _positive("image_height_px", height))
        return ground_scale(alt, focal, sensor, w, src() or "manual")  # type: ignore[arg-type]
    except ValueError:
        if strict:
            raise
        return None


def to_pixels(metres: float, scale: GroundScale) -> float:
    """A ground length in metres as pixels at ``scale``; ValueError for negative or non-finite lengths."""
    m = float(metres)
    if not math.isfinite(m) or m < 0:
        raise ValueError(f"length must be a non-negative finite number of metres, got {metres!r}")
    return scale.to_pixels(m)


def to_metres(pixels: float, scale: GroundScale | None) -> float | None:
    """A length in pixels as metres at ``scale``; None without a scale."""
    return None if scale is None else scale.to_metres(pixels)


def format_distance(pixels: float, scale: GroundScale | None) -> str:
    """E.g. ``123 px = 0.92 m @ 0.75 cm/px (exif)``, or ``123 px (no ground scale)``: the scale always shown."""
    if scale is None:
        return f"{pixels:.0f} px (no ground scale)"
    return f"{pixels:.0f} px = {scale.to_metres(pixels):.3g} m @ {scale.label()}"
