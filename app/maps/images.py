"""Stored pictures read back as arrays: :func:`read_png` (a class mask, confidence map or levels PNG, a frame's
JPEG) decoded by OpenCV as stored."""

from __future__ import annotations

import cv2
import numpy as np

from app.storage import Storage


def read_png(storage: Storage, kind: str, name: str, flags: int = cv2.IMREAD_UNCHANGED, ext: str = "") -> np.ndarray:
    """The stored file ``kind``/``name`` decoded with OpenCV's ``flags`` (as stored: one channel for a mask);
    :class:`ValueError` when it does not decode."""
    arr = cv2.imdecode(np.frombuffer(storage.read(kind, name, ext), np.uint8), flags)
    if arr is None:
        raise ValueError(f"stored {kind} {name} does not decode")
    return arr
