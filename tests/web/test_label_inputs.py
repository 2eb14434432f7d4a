"""Hostile label inputs: a mask PNG declaring a huge image is refused from its header, before any decoding;
odd parent references are a 422, not a 500."""

from __future__ import annotations

import resource
import struct
import time
import zlib

import pytest

from app.services.errors import Invalid
from app.services.labels import _parse_parent, decode_mask


def _png_header_only(width: int, height: int) -> bytes:
    """A PNG signature and a valid IHDR chunk (8-bit grey) for ``width`` x ``height``, then a tiny IDAT + IEND."""
    def chunk(kind: bytes, body: bytes) -> bytes:
        return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"\0" * 64)) + chunk(b"IEND", b"")


def test_a_declared_30000x30000_mask_is_refused_before_decoding():
    bomb = _png_header_only(30000, 30000)
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t0 = time.perf_counter()
    with pytest.raises(Invalid, match="30000x30000 is 900.0 Mpx, over the limit of 64.0 Mpx"):
        decode_mask(bomb, 300, 200)
    assert time.perf_counter() - t0 < 1.0
    assert resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before < 100_000  # KiB: nothing was decoded


def test_a_mask_of_the_wrong_size_is_refused_from_its_header():
    with pytest.raises(Invalid, match="mask: 301x200, the image is 300x200"):
        decode_mask(_png_header_only(301, 200), 300, 200)
    with pytest.raises(Invalid, match="not a PNG"):
        decode_mask(b"GIF89a....", 300, 200)


@pytest.mark.parametrize("parent", ["label:²", "label:١٢", "prediction:", "label:-1", "mask:3", "label"])
def test_odd_parent_references_are_invalid(parent):
    with pytest.raises(Invalid, match="expected 'prediction:ID' or 'label:ID'"):
        _parse_parent(parent)
