"""What the map engine reads of the records it is handed: a stored media, its prediction, its map of record (an
accepted label), its flight and a video run's frame, as read-only protocols of their fields.

The database rows (``app.models``) have these fields, so the services hand their rows in as they are; the engine
names no ORM class (tests/test_layering.py), only the fields it draws from, and anything with those fields (a
test's plain object) draws the same maps. The relationships listed (``media.flight``, ``media.predictions``,
``prediction.media``, ``frame.frame_prediction``) are read as attributes; a service loads them before it hands
the row in when it keeps no session open.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol


class StoredFlight(Protocol):
    """A flight's ground-scale fields (:func:`app.maps.ground.media_scale`): height above ground and camera."""

    @property
    def altitude_m(self) -> float | None: ...
    @property
    def sensor_width_mm(self) -> float | None: ...
    @property
    def focal_length_mm(self) -> float | None: ...


class StoredMedia(Protocol):
    """An uploaded image, an orthomosaic or a sampled video frame: its stored file, size, preview levels and EXIF."""

    @property
    def id(self) -> int: ...
    @property
    def filename(self) -> str: ...
    @property
    def mime(self) -> str: ...
    @property
    def sha256(self) -> str: ...
    @property
    def width(self) -> int: ...
    @property
    def height(self) -> int: ...
    @property
    def preview_sizes(self) -> Sequence[int] | None: ...
    @property
    def altitude_m(self) -> float | None: ...
    @property
    def focal_length_mm(self) -> float | None: ...
    @property
    def flight(self) -> StoredFlight | None: ...
    @property
    def predictions(self) -> Sequence[StoredPrediction]: ...  # oldest first


class StoredPrediction(Protocol):
    """A prediction: its status, the stored maps it made (by sha256) and what it counted."""

    @property
    def id(self) -> int: ...
    @property
    def status(self) -> str: ...
    @property
    def mask_sha256(self) -> str | None: ...
    @property
    def confidence_sha256(self) -> str | None: ...
    @property
    def probs_sha256(self) -> str | None: ...
    @property
    def class_shares(self) -> Sequence[float] | None: ...
    @property
    def domain(self) -> dict | None: ...
    @property
    def media(self) -> StoredMedia: ...


class StoredLabel(Protocol):
    """An accepted label, the map of record: its class mask and whether it is certified (all record)."""

    @property
    def mask_sha256(self) -> str: ...
    @property
    def certified(self) -> bool: ...


class StoredFrame(Protocol):
    """A sampled frame of a video run: the prediction that run made on it."""

    @property
    def frame_prediction(self) -> StoredPrediction: ...
