"""Uploads: validate each file fully before storing anything, then store files + rows + a queued job.

A file is refused (with a message naming it) when empty, over the byte or pixel limit, not a
JPEG/PNG/TIFF, or truncated, or when the same bytes (sha256) are already in the flight (the refusal names that
media, ``media_id``); refused files leave nothing behind, and the other files still go in.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import PurePosixPath

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session

from app import models
from app.config import Settings
from app.imaging import ImageError, check_jpeg_data, decode_image, image_format, read_exif
from app.maps.images import store_working_copy
from app.maps.previews import EXTENSIONS, make_previews
from app.schemas import UploadDuplicate, UploadRefused
from app.services import audit
from app.services.geo import upload_georef
from app.services.media import LISTED
from app.services.processing import queue_prediction
from app.services.video import uploads as video_uploads
from app.storage import Storage
from app.video.probe import VideoError, is_video_name


@dataclass
class _Checked:
    filename: str
    data: bytes
    mime: str
    rgb: np.ndarray


def clean_filename(name: str | None) -> str:
    """The last path component of a client file name, at most 255 characters."""
    base = PurePosixPath((name or "").replace("\\", "/")).name.strip()
    return (base or "unnamed")[:255]


def _too_large(filename: str, settings: Settings) -> ImageError:
    return ImageError(f"{filename}: larger than the upload limit of {settings.max_upload_bytes / 1e6:.1f} MB")


def _check(filename: str, data: bytes, settings: Settings) -> _Checked:
    if len(data) > settings.max_upload_bytes:
        raise _too_large(filename, settings)
    mime, _, _ = image_format(data, filename, settings.max_pixels)  # header first: bombs never decode
    rgb = decode_image(data, filename, settings.max_pixels)
    check_jpeg_data(data, filename)  # a header claiming more than the data holds (decoded grey by Pillow)
    return _Checked(filename, data, mime, rgb)


def _store(session: Session, storage: Storage, flight: models.Flight, item: _Checked, actor: str) -> models.Media:
    sha = storage.put("image", item.data, ext=EXTENSIONS[item.mime])
    store_working_copy(storage, sha, item.data, item.rgb)  # the one decode: later reads take its pixels
    exif = read_exif(item.data)
    h, w = item.rgb.shape[:2]
    media = models.Media(
        flight=flight, filename=item.filename, mime=item.mime, width=w, height=h, size_bytes=len(item.data),
        sha256=sha, preview_sizes=make_previews(storage, sha, item.rgb, item.mime), altitude_m=exif.get("altitude_m"),
        camera=exif.get("camera"), focal_length_mm=exif.get("focal_length_mm"), taken_at=exif.get("taken_at"),
        georef=upload_georef(item.data, flight, w, h, item.mime),
    )
    session.add(media)
    queue_prediction(session, media, actor)
    return media


def _duplicate(session: Session, flight: models.Flight, name: str, data: bytes,
               stored: list[models.Media | UploadRefused]) -> UploadDuplicate | None:
    """A refusal when the flight already holds these bytes (an earlier upload, or a file before this one in the
    same upload), naming the media that has them; else None."""
    sha = hashlib.sha256(data).hexdigest()
    same = next((m for m in stored if isinstance(m, models.Media) and m.sha256 == sha), None)
    if same is None:
        same = session.scalars(select(models.Media).where(models.Media.flight_id == flight.id, LISTED,
                                                          models.Media.sha256 == sha).order_by(models.Media.id)).first()
    if same is None:
        return None
    session.flush()  # an earlier file of this upload gets its id
    return UploadDuplicate(filename=name, media_id=same.id,
                         error=f"{name}: already in this flight as {same.filename} (media {same.id}); not stored again")


def add_files(session: Session, storage: Storage, settings: Settings, flight: models.Flight,
              files: Iterable[tuple[str | None, Callable[[], bytes | None]]], video_options=None, *,
              actor: str = "system") -> list[models.Media | UploadRefused]:
    """Store every valid file of one upload into ``flight``; one result per file, in order.

    ``files`` are (client file name, read) pairs, read one at a time; ``read()`` gives None for a file that
    was over the upload limit (the request reader stopped keeping it). Videos (by extension) go to
    :func:`app.services.video.uploads.store_upload` with ``video_options``."""
    results: list[models.Media | UploadRefused] = []
    for raw_name, read in files:
        name = clean_filename(raw_name)
        try:
            data = read()
            if data is None:
                raise _too_large(name, settings)
            if (refused := _duplicate(session, flight, name, data, results)) is not None:
                results.append(refused)
            elif is_video_name(name):
                results.append(video_uploads.store_upload(session, storage, settings, flight, name, data, video_options,
                                                  actor=actor))
            else:
                results.append(_store(session, storage, flight, _check(name, data, settings), actor))
        except (ImageError, VideoError) as exc:
            results.append(UploadRefused(filename=name, error=str(exc)))
    session.flush()
    for r in results:
        if isinstance(r, models.Media):
            audit.record(session, actor=actor, action="media.upload", object_type="media", object_id=r.id,
                         after=r.sha256)
    session.commit()
    return results
