"""The superpixels of a media for the editor's magic wand: SLIC on the stored image at its working size
(:data:`MAX_SIDE`: read from the smallest stored level that large, a preview, not a full decode), cached by
content (``superpixels/<image sha>_<params>.png``, ids as R + 256 G)."""

from __future__ import annotations

import threading

from app.maps.images import rgb_at_least
from app.maps.records import StoredMedia
from app.ml.superpixels import encode_ids, slic
from app.risk.render import encode_png
from app.storage import Storage

N_SEGMENTS, COMPACTNESS, MAX_SIDE = 2000, 10, 1024
_lock = threading.Lock()  # one computation at a time (CPU heavy); later callers find the cached file


def png(storage: Storage, media: StoredMedia) -> bytes:
    name = f"{media.sha256}_slic{N_SEGMENTS}c{COMPACTNESS}s{MAX_SIDE}"
    path = storage.path("superpixels", name)
    if path.is_file():
        return path.read_bytes()
    with _lock:
        if path.is_file():
            return path.read_bytes()
        rgb = rgb_at_least(storage, media, MAX_SIDE)
        out = encode_png(encode_ids(slic(rgb, N_SEGMENTS, COMPACTNESS, max_side=MAX_SIDE)), compression=6)
        storage.put("superpixels", out, name=name)
        return out
