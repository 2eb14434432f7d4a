"""Stored pictures read back as arrays: :func:`read_png` (a class mask, confidence map or levels PNG, a frame's
JPEG) decoded by OpenCV as stored, and an uploaded image's pixels.

An upload is decoded once, at upload (:func:`store_working_copy`): an original that takes more than one pass
over its pixels to decode (a progressive JPEG: a pass per scan; a TIFF) leaves its pixels in the store's
working copy, a lossless PNG (``work/<image sha>.png``, EXIF orientation applied), and everything that reads
the image's pixels afterwards (inference, the full-size overlay, superpixels, GrabCut, retraining) reads
:func:`media_rgb`: the working copy, or the original where it is its own (a baseline JPEG or a PNG). The
assisted tools read no more than they need (:func:`rgb_at_least`: the smallest stored level, a preview, that
is large enough).
"""

from __future__ import annotations

import cv2
import numpy as np

from app.imaging import decode_image, single_pass
from app.maps.previews import EXTENSIONS
from app.maps.records import StoredMedia
from app.risk.render import encode_png
from app.storage import Storage

WORK_COMPRESSION = 1
"""Deflate level of the working copy (fast to write and to read; photographs deflate little more at 9)."""


def read_png(storage: Storage, kind: str, name: str, flags: int = cv2.IMREAD_UNCHANGED, ext: str = "") -> np.ndarray:
    """The stored file ``kind``/``name`` decoded with OpenCV's ``flags`` (as stored: one channel for a mask);
    :class:`ValueError` when it does not decode."""
    arr = cv2.imdecode(np.frombuffer(storage.read(kind, name, ext), np.uint8), flags)
    if arr is None:
        raise ValueError(f"stored {kind} {name} does not decode")
    return arr


def store_working_copy(storage: Storage, sha: str, data: bytes, rgb: np.ndarray) -> bool:
    """At upload, with the original ``data`` (stored as ``sha``) and its decoded pixels ``rgb``: store them as
    the working copy unless the original decodes in one pass; whether it did."""
    if single_pass(data):
        return False
    storage.put("work", encode_png(rgb, WORK_COMPRESSION, flat=False), name=sha)
    return True


def working_rgb(storage: Storage, sha: str, ext: str, pixels: int, name: str = "image") -> np.ndarray:
    """The (H, W, 3) uint8 RGB pixels of the stored image ``sha`` (original extension ``ext``, ``pixels`` = W x H):
    its working copy where the upload left one, else its original."""
    work = storage.path("work", sha)
    data = work.read_bytes() if work.is_file() else storage.read("image", sha, ext)
    return decode_image(data, name, max_pixels=max(pixels, 1))


def media_rgb(storage: Storage, media: StoredMedia) -> np.ndarray:
    """:func:`working_rgb` of an uploaded image or a sampled frame."""
    return working_rgb(storage, media.sha256, EXTENSIONS[media.mime], media.width * media.height, media.filename)


def rgb_at_least(storage: Storage, media: StoredMedia, side: int) -> np.ndarray:
    """The image at the smallest stored level whose longest side is at least ``side`` px: a preview
    (``media.preview_sizes``), else the full size (:func:`media_rgb`)."""
    full = max(media.width, media.height)
    level = min((s for s in media.preview_sizes or () if side <= s < full), default=None)
    if level is None:
        return media_rgb(storage, media)
    return decode_image(storage.read("preview", f"{media.sha256}_{level}"), media.filename,
                        max_pixels=max(media.width * media.height, 1))
