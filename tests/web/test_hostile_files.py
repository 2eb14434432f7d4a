"""A corpus of corrupt and hostile uploads: each is refused with a 4xx naming the file, and nothing is stored."""

from __future__ import annotations

import struct
import zlib

import pytest

from app.storage import Storage
from tests.web.conftest import encode, synthetic_rgb


def _png_header(width: int, height: int) -> bytes:
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    chunk = b"IHDR" + ihdr
    return b"\x89PNG\r\n\x1a\n" + struct.pack(">I", 13) + chunk + struct.pack(">I", zlib.crc32(chunk))


JPEG = encode(synthetic_rgb())
PNG = encode(synthetic_rgb(), "PNG")
CORPUS = {
    "zero.jpg": b"",
    "truncated.jpg": JPEG[: len(JPEG) // 3],
    "truncated.png": PNG[: len(PNG) // 2],
    "header-only.png": PNG[:33],
    "huge-dimensions.png": _png_header(100_000, 100_000) + b"\x00" * 64,
    "html-polyglot.jpg": b"<html><script>alert(1)</script></html>" + JPEG,
    "zip-as.png": b"PK\x03\x04" + b"\x00" * 200,
    "script.html": b"<script>alert(1)</script>",
    "svg.png": b'<svg xmlns="http://www.w3.org/2000/svg"><script>alert(1)</script></svg>',
    "../../../etc/passwd": b"root:x:0:0:root:/root:/bin/bash\n",
}


@pytest.mark.parametrize("name", sorted(CORPUS))
def test_hostile_file_is_refused_and_nothing_stored(client, settings, name):
    flight = client.post("/api/flights", json={"name": "hostile"}).json()["id"]
    r = client.post(f"/api/flights/{flight}/media", files=[("files", (name, CORPUS[name], "image/jpeg"))])
    assert 400 <= r.status_code < 500, (name, r.status_code, r.text)
    assert Storage(settings.files_dir).files() == []
    assert client.get(f"/api/flights/{flight}/media").json() == []
