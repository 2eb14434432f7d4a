"""Uploads: validate each file fully before storing anything, then store files + rows + a queued job.

A file is refused (with a message naming it) when empty, over the byte or pixel limit, not a
JPEG/PNG/TIFF, or truncated (an orthomosaic: over its own limits, or not 8-bit with 1, 3 or 4 bands), or when
the same bytes (sha256) are already in the flight (the refusal names that media, ``media_id``); refused files
leave nothing behind, and the other files still go in.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import PurePosixPath
from typing import BinaryIO, Protocol

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session

from app import models
from app.config import Settings
from app.geo.raster import RasterError
from app.imaging import ImageError, check_jpeg_data, decode_image, image_format, read_exif
from app.maps.images import store_working_copy
from app.maps.previews import EXTENSIONS, make_previews
from app.schemas import UploadDuplicate, UploadRefused
from app.services import audit, orthomosaics
from app.services.geo import upload_georef
from app.services.media import LISTED
from app.services.processing import queue_prediction
from app.services.video import uploads as video_uploads
from app.storage import Storage
from app.video.probe import VideoError, is_video_name


class UploadedFile(Protocol):
    """One file of an upload as the request reader kept it (``app.request_body.FilePart``): ``read()`` its bytes
    and ``stream()`` its file, both None when it was over the reader's cap; ``size`` in bytes."""

    filename: str
    size: int

    def read(self) -> bytes | None: ...

    def stream(self) -> BinaryIO | None: ...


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
    ortho = (f" (a georeferenced orthomosaic: {settings.max_ortho_bytes / 1e6:.1f} MB)"
             if filename.lower().endswith((".tif", ".tiff")) else "")
    return ImageError(f"{filename}: larger than the upload limit of {settings.max_upload_bytes / 1e6:.1f} MB{ortho}")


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


def _duplicate(session: Session, flight: models.Flight, name: str, sha: str,
               stored: list[models.Media | UploadRefused]) -> UploadDuplicate | None:
    """A refusal when the flight already holds the bytes of sha256 ``sha`` (an earlier upload, or a file before
    this one in the same upload), naming the media that has them; else None."""
    same = next((m for m in stored if isinstance(m, models.Media) and m.sha256 == sha), None)
    if same is None:
        same = session.scalars(select(models.Media).where(models.Media.flight_id == flight.id, LISTED,
                                                          models.Media.sha256 == sha).order_by(models.Media.id)).first()
    if same is None:
        return None
    session.flush()  # an earlier file of this upload gets its id
    return UploadDuplicate(filename=name, media_id=same.id,
                         error=f"{name}: already in this flight as {same.filename} (media {same.id}); not stored again")


def _ortho(session: Session, storage: Storage, settings: Settings, flight: models.Flight, name: str,
           file: UploadedFile, stored: list[models.Media | UploadRefused], actor: str
           ) -> models.Media | UploadRefused | None:
    """The file as an orthomosaic (copied from its stream; :mod:`app.services.orthomosaics`), or None when it is
    not one."""
    item = orthomosaics.spool(storage, settings, name, file.stream())
    if item is None:
        return None
    if (refused := _duplicate(session, flight, name, item.sha256, stored)) is not None:
        item.discard()
        return refused
    try:
        media = orthomosaics.store(session, storage, flight, item, name)
        queue_prediction(session, media, actor)
        return media
    finally:
        item.discard()  # gone once adopted; removed if storing failed


def add_files(session: Session, storage: Storage, settings: Settings, flight: models.Flight,
              files: Iterable[UploadedFile], video_options=None, *,
              actor: str = "system") -> list[models.Media | UploadRefused]:
    """Store every valid file of one upload into ``flight``; one result per file, in order.

    ``files`` are read one at a time; one whose ``read()`` gives None was over the reader's cap. A georeferenced
    GeoTIFF over ``settings.ortho_min_pixels`` is an orthomosaic (:func:`_ortho`, up to ``max_ortho_bytes``),
    anything else is read only when within ``max_upload_bytes``. Videos (by extension) go to
    :func:`app.services.video.uploads.store_upload` with ``video_options``."""
    results: list[models.Media | UploadRefused] = []
    for file in files:
        name = clean_filename(file.filename)
        try:
            if (ortho := _ortho(session, storage, settings, flight, name, file, results, actor)) is not None:
                results.append(ortho)
                continue
            data = file.read() if file.size <= settings.max_upload_bytes else None
            if data is None:
                raise _too_large(name, settings)
            if (refused := _duplicate(session, flight, name, hashlib.sha256(data).hexdigest(), results)) is not None:
                results.append(refused)
            elif is_video_name(name):
                results.append(video_uploads.store_upload(session, storage, settings, flight, name, data, video_options,
                                                  actor=actor))
            else:
                results.append(_store(session, storage, flight, _check(name, data, settings), actor))
        except (ImageError, VideoError, RasterError) as exc:
            results.append(UploadRefused(filename=name, error=str(exc)))
    session.flush()
    for r in results:
        if isinstance(r, models.Media):
            audit.record(session, actor=actor, action="media.upload", object_type="media", object_id=r.id,
                         after=r.sha256)
    session.commit()
    return results
