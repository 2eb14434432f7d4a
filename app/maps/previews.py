"""Stored image levels: the file extension per MIME type, the preview pyramid (longest sides
:data:`PREVIEW_SIZES`, JPEG, named ``<image sha>_<size>``), making it at upload and choosing the level that
serves a request."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from app.maps.records import StoredMedia
from app.ml.processing import fit_longest
from app.risk.render import encode_jpeg
from app.storage import Storage

PREVIEW_SIZES = (256, 1024, 2048)
"""Longest side of the stored preview levels (only those smaller than the image are made)."""
EXTENSIONS = {"image/jpeg": ".jpg", "image/png": ".png", "image/tiff": ".tif"}
BROWSER_MIMES = ("image/jpeg", "image/png")
"""Originals browsers can show; others (TIFF) also get a full-size JPEG preview."""


def make_previews(storage: Storage, sha: str, rgb: np.ndarray, mime: str) -> list[int]:
    """Store the preview levels of an image (those smaller than it; a non-browser format also at full size);
    returns their sizes."""
    h, w = rgb.shape[:2]
    sizes = [s for s in PREVIEW_SIZES if s < max(w, h)]
    if mime not in BROWSER_MIMES:
        sizes.append(max(w, h))
    for size in sizes:
        small = cv2.resize(rgb, fit_longest(w, h, size), interpolation=cv2.INTER_AREA)
        storage.put("preview", encode_jpeg(small, 85), name=f"{sha}_{size}")
    return sizes


def snap_size(media: StoredMedia, size: int | None) -> int | None:
    """The pyramid level serving a request for ``size`` px (longest side); None = full resolution."""
    if size is None:
        return None
    level = next((s for s in PREVIEW_SIZES if s >= size), None)
    return None if level is None or level >= max(media.width, media.height) else level


def image_file(storage: Storage, media: StoredMedia, size: int | None) -> tuple[Path, str]:
    """(path, MIME) of the stored image level closest above ``size``; the original at full size (a TIFF: its
    full-size JPEG; an orthomosaic, which has none, its largest preview)."""
    level = snap_size(media, size)
    if level is not None:
        return storage.path("preview", f"{media.sha256}_{level}"), "image/jpeg"
    if media.mime in BROWSER_MIMES:
        return storage.path("image", media.sha256, EXTENSIONS[media.mime]), media.mime
    full = max(media.width, media.height)
    largest = full if full in (media.preview_sizes or [full]) else max(media.preview_sizes)
    return storage.path("preview", f"{media.sha256}_{largest}"), "image/jpeg"


