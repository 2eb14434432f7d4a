"""The ground scale of a stored media (flight metadata over EXIF) and the safety-buffer radii it gives."""

from __future__ import annotations

from app.maps.records import StoredFlight, StoredMedia
from app.risk.buffers import SafetyBuffers
from app.risk.scale import GroundScale, scale_from_metadata


def media_scale(media: StoredMedia, flight: StoredFlight | None = None) -> GroundScale | None:
    """Ground scale of a media: the flight's height above ground, sensor width and focal length override
    the media's EXIF (whose GPS altitude is usually above sea level)."""
    flight = flight if flight is not None else media.flight
    exif = {"altitude_m": media.altitude_m, "focal_length_mm": media.focal_length_mm}
    fl = {"altitude_agl_m": getattr(flight, "altitude_m", None),
          "sensor_width_mm": getattr(flight, "sensor_width_mm", None),
          "focal_length_mm": getattr(flight, "focal_length_mm", None)}
    return scale_from_metadata({k: v for k, v in exif.items() if v is not None},
                               {k: v for k, v in fl.items() if v is not None},
                               image_width_px=media.width, image_height_px=media.height)


def buffer_radii(media: StoredMedia, buffers: SafetyBuffers) -> tuple[tuple[int, float], ...]:
    """(level, radius in full-resolution pixels) of ``buffers`` on ``media`` (metres where its scale is known)."""
    scale = media_scale(media)
    return tuple(sorted(buffers.radii_px(scale.metres_per_pixel if scale else None).items()))
