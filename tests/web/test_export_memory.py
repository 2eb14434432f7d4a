"""labels.zip is streamed: images are copied into it in chunks, so building it holds less than one image
(tracemalloc peak, against files of 3 MB each), and the HTTP response is streamed from a temp file of the data
dir that is gone afterwards."""

from __future__ import annotations

import io
import json
import tracemalloc
import zipfile

import numpy as np

from app.db import make_engine, make_session_factory
from app.risk.render import encode_png
from app.services import exports
from app.storage import Storage
from tests.web.conftest import bearer, encode, wait_job


def _flight_of_accepted(c, rng, n: int) -> tuple[int, list[int]]:
    fid = c.post("/api/flights", json={"name": f"export {n}"}, headers=bearer("analyst")).json()["id"]
    sizes = []
    for i in range(n):
        data = encode(rng.integers(0, 255, (900, 1200, 3), dtype=np.uint8), "PNG")  # ~3 MB, incompressible
        sizes.append(len(data))
        (item,) = c.post(f"/api/flights/{fid}/media", headers=bearer("analyst"),
                         files=[("files", (f"{i}.png", data, "image/png"))]).json()
        wait_job(lambda p: c.get(p, headers=bearer("analyst")), item["prediction"]["job"]["id"])
        label = c.post(f"/api/media/{item['id']}/labels", data={"parent": f"prediction:{item['prediction']['id']}"},
                       files={"mask": ("m.png", encode_png(np.full((900, 1200), 3, np.uint8)), "image/png")},
                       headers=bearer("annotator")).json()
        c.post(f"/api/labels/{label['id']}/submit", headers=bearer("annotator"))
        assert c.post(f"/api/labels/{label['id']}/review", json={"decision": "accept"},
                      headers=bearer("analyst")).status_code == 200
    return fid, sizes


def _peak(session, storage, fid) -> int:
    tracemalloc.start()
    exports.write_zip(_Sink(), session, storage, fid)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return peak


def _peaks_and_zip(settings, small: int, large: int) -> tuple[int, int, io.BytesIO]:
    """labels.zip's traced peak for flight ``small`` and flight ``large``, and the whole zip of ``large``."""
    engine = make_engine(settings.database_url)
    storage, out = Storage(settings.files_dir), io.BytesIO()
    with make_session_factory(engine)() as session:
        peaks = _peak(session, storage, small), _peak(session, storage, large)
        exports.write_zip(out, session, storage, large)
    engine.dispose()
    return *peaks, out


def test_labels_zip_memory_does_not_grow_with_the_files(app_client, settings):
    c, rng = app_client, np.random.default_rng(1)
    one, _ = _flight_of_accepted(c, rng, 1)
    five, sizes = _flight_of_accepted(c, rng, 5)
    peak_one, peak_five, out = _peaks_and_zip(settings, one, five)
    assert peak_five < 1.3 * peak_one, (peak_one, peak_five)  # bounded by one image's work, not by the export
    assert peak_five < sum(sizes) / 2, f"peak {peak_five / 1e6:.1f} MB for {sum(sizes) / 1e6:.1f} MB of images"
    assert len(zipfile.ZipFile(out).namelist()) == 5 * 2 + 3
    r = c.get(f"/api/exports/labels.zip?flight={five}", headers=bearer("analyst"))
    assert r.status_code == 200 and r.content == out.getvalue()  # the same deterministic bytes, streamed
    assert not list(settings.temp_dir.iterdir())


class _Sink(io.RawIOBase):
    """A write-only file that keeps nothing (so the zip's own bytes do not count in the peak)."""

    def __init__(self):
        self.pos = 0

    def writable(self):
        return True

    def write(self, b):
        self.pos += len(b)
        return len(b)

    def tell(self):
        return self.pos

    def seekable(self):
        return False


def _decode_rle(seg: dict) -> np.ndarray:
    h, w = seg["size"]
    flat = np.repeat(np.arange(len(seg["counts"])) % 2 == 1, seg["counts"])
    return flat.reshape((w, h)).T


def test_coco_rle_is_streamed_and_exact_for_a_checkerboard_label(app_client, settings):
    """Issue 35 (4): a checkerboard label (a run per pixel) is exported without its RLE counts all in memory:
    the export's peak stays within a few MB of a flat label's, and the counts decode back to the label."""
    c, rng = app_client, np.random.default_rng(2)
    flat, _ = _flight_of_accepted(c, rng, 1)
    fid = c.post("/api/flights", json={"name": "checker"}, headers=bearer("analyst")).json()["id"]
    (item,) = c.post(f"/api/flights/{fid}/media", headers=bearer("analyst"),
                     files=[("files", ("c.png", encode(rng.integers(0, 255, (900, 1200, 3), dtype=np.uint8), "PNG"),
                                       "image/png"))]).json()
    wait_job(lambda p: c.get(p, headers=bearer("analyst")), item["prediction"]["job"]["id"])
    y, x = np.mgrid[0:900, 0:1200]
    checker = np.where((x + y) % 2 == 0, 3, 1).astype(np.uint8)
    label = c.post(f"/api/media/{item['id']}/labels", data={"parent": f"prediction:{item['prediction']['id']}"},
                   files={"mask": ("m.png", encode_png(checker), "image/png")}, headers=bearer("annotator")).json()
    c.post(f"/api/labels/{label['id']}/submit", headers=bearer("annotator"))
    c.post(f"/api/labels/{label['id']}/review", json={"decision": "accept"}, headers=bearer("analyst"))
    peak_flat, peak_checker, out = _peaks_and_zip(settings, flat, fid)
    print(f"\nlabels.zip peak (tracemalloc): flat label {peak_flat / 1e6:.1f} MB, checkerboard "
          f"{peak_checker / 1e6:.1f} MB")
    assert peak_checker < peak_flat + 8e6  # in memory, the 1.08 M counts alone were ~9 MB of list, more as JSON
    coco = json.loads(zipfile.ZipFile(out).read("coco.json"))
    by_class = {a["category_id"]: a for a in coco["annotations"]}
    assert set(by_class) == {1, 3} and coco["images"][0]["width"] == 1200
    for cid, a in by_class.items():
        assert np.array_equal(_decode_rle(a["segmentation"]), checker == cid) and a["area"] == 540_000
