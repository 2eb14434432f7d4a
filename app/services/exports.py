"""Dataset export of accepted labels: a zip in SDD layout (``images/``, ``labels/`` id PNGs, ``class_dict.csv``),
``manifest.json`` (label versions, hashes, authors, model and table versions) and ``coco.json`` (RLE).

Deterministic: entries sorted, fixed timestamps and permissions, no export time, JSON with sorted keys,
so the same accepted labels give the same bytes. A corrected video frame (a media of kind ``frame``) is
exported like an image: its names carry the video's media id, the frame index and the time, and its
manifest item a ``frame`` entry (``app.services.video.runs.frame_facts``: video media id and file name, index,
``t_s``, the newest run that sampled it and the frame's position there).
"""

from __future__ import annotations

import hashlib
import json
import re
import shutil
import tempfile
import zipfile
from collections.abc import Callable, Iterator
from functools import partial
from pathlib import Path, PurePosixPath
from typing import BinaryIO

import numpy as np
from sqlalchemy.orm import Session

from app import models
from app.maps.previews import EXTENSIONS
from app.risk.taxonomy import CLASSES, IGNORE_INDEX
from app.services import labels as label_service
from app.services import risk_tables
from app.services.errors import NotFound
from app.services.video import runs as video_runs
from app.storage import Storage

ZIP_TIME = (1980, 1, 1, 0, 0, 0)
FORMAT = "groundrisk-labels/1"


def _stem(media: models.Media) -> str:
    base = re.sub(r"[^A-Za-z0-9._-]+", "_", PurePosixPath(media.filename).stem)[:80] or "image"
    return f"{media.id:06d}_{base}"


def class_dict_csv() -> str:
    return "name, r, g, b\n" + "".join(f"{c.name}, {c.color[0]}, {c.color[1]}, {c.color[2]}\n" for c in CLASSES)


RLE_BLOCK_PIXELS = 1 << 16
"""About how many pixels of a mask are turned into RLE counts (and written) at a time (:func:`rle_counts`)."""


def rle_counts(mask: np.ndarray, block_pixels: int = RLE_BLOCK_PIXELS) -> Iterator[np.ndarray]:
    """The COCO uncompressed RLE counts of a boolean (H, W) mask (column-major runs, starting with a 0-run), a
    block of whole columns at a time: a checkerboard's millions of runs are never all in memory at once."""
    value, run = False, 0  # the run open at the end of the blocks so far
    block = max(1, block_pixels // max(mask.shape[0], 1))
    for c0 in range(0, mask.shape[1], block):
        flat = np.asarray(mask[:, c0:c0 + block], dtype=bool).ravel(order="F")
        edges = np.flatnonzero(flat[1:] != flat[:-1]) + 1  # bool compare: no int copies of the block
        if flat[0] != value:
            edges = np.concatenate([[0], edges])
        if not edges.size:
            run += flat.size
            continue
        counts = np.empty(edges.size, np.int64)
        counts[0], counts[1:] = run + edges[0], np.diff(edges)
        yield counts
        value, run = bool(flat[-1]), flat.size - int(edges[-1])
    yield np.array([run], np.int64)


def _write_annotation(f: BinaryIO, annotation: dict, mask: np.ndarray) -> None:
    """One COCO annotation (sorted keys, ``segmentation`` last) with its RLE counts written as they are made."""
    f.write(json.dumps(annotation, sort_keys=True)[:-1].encode() + b', "segmentation": {"counts": [')
    first = True
    for part in rle_counts(mask):
        f.write((b"" if first else b",") + ",".join(map(str, part.tolist())).encode())
        first = False
    f.write(f'], "size": [{int(mask.shape[0])}, {int(mask.shape[1])}]}}}}'.encode())


def _bbox(mask: np.ndarray) -> list[int]:
    """[x, y, w, h] of a non-empty mask, from its row and column projections (no per-pixel index arrays)."""
    ys, xs = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    return [int(xs[0]), int(ys[0]), int(xs[-1] - xs[0] + 1), int(ys[-1] - ys[0] + 1)]


def _entry(zf: zipfile.ZipFile, name: str, source: bytes | Path) -> None:
    """One deterministic entry; a stored file (``Path``) is copied in 1 MiB chunks, never read whole."""
    info = zipfile.ZipInfo(name, date_time=ZIP_TIME)
    info.compress_type = zipfile.ZIP_DEFLATED
    info.external_attr = 0o644 << 16
    info.create_system = 3
    if isinstance(source, bytes):
        zf.writestr(info, source, compresslevel=6)
        return
    info.file_size = source.stat().st_size  # known up front: no data descriptor, the same bytes as writestr
    with source.open("rb") as f, zf.open(info, "w") as out:  # at the ZipFile's compresslevel (6)
        shutil.copyfileobj(f, out, 1 << 20)


def _json(obj) -> bytes:
    return (json.dumps(obj, indent=1, sort_keys=True) + "\n").encode()


def write_zip(out: BinaryIO, session: Session, storage: Storage, flight_id: int | None = None) -> dict:
    """Write the zip of the newest accepted label of every media of ``flight_id`` (or all flights) to ``out``;
    returns the manifest. One image is in memory at a time: a first pass reads the masks (hashes, COCO RLE
    written to a temp file of the data dir as it is computed), then the entries are written in name order, each
    read from storage (or that file) as it is written."""
    if flight_id is not None and session.get(models.Flight, flight_id) is None:
        raise NotFound(f"flight {flight_id} not found")
    rows = label_service.accepted(session, flight_id)
    table = risk_tables.resolve(session)
    entries: dict[str, Callable[[], bytes] | Path] = {}
    items, images, annotations = [], [], 0
    tmp_dir = storage.root / "tmp"
    tmp_dir.mkdir(parents=True, exist_ok=True)
    coco = tempfile.NamedTemporaryFile(dir=tmp_dir, prefix=".coco-", suffix=".json", delete=False)  # noqa: SIM115
    coco_path = Path(coco.name)
    try:
        with coco:
            coco.write(b'{"annotations": [')
            for n, label in enumerate(rows, 1):
                annotations = _add_label(session, storage, coco, n, label, entries, items, images, annotations)
            coco.write(b'\n], "categories": ' + json.dumps([{"id": c.id, "name": c.name} for c in CLASSES]).encode()
                       + b', "images": ' + json.dumps(images, sort_keys=True).encode() + b"}\n")
        manifest = {
            "format": FORMAT, "flight_id": flight_id, "count": len(items), "items": items,
            "classes": [{"id": c.id, "name": c.name, "color": list(c.color)} for c in CLASSES],
            "ignore_index": IGNORE_INDEX,
            "risk_table": {"id": table.id, "name": table.name, "version": table.version, "levels": list(table.levels)},
        }
        entries["class_dict.csv"] = class_dict_csv().encode
        entries["manifest.json"] = partial(_json, manifest)
        entries["coco.json"] = coco_path
        with zipfile.ZipFile(out, "w", compresslevel=6) as zf:
            for name in sorted(entries):
                source = entries[name]
                _entry(zf, name, source if isinstance(source, Path) else source())
    finally:
        coco_path.unlink(missing_ok=True)
    return manifest


def _add_label(session: Session, storage: Storage, coco: BinaryIO, n: int, label: models.Label, entries: dict,
               items: list, images: list, annotations: int) -> int:
    """Label ``n`` of the export: its entries, manifest item, COCO image and annotations (written to ``coco``);
    returns the count of annotations so far."""
    media = label.media
    stem = _stem(media)
    ext = EXTENSIONS[media.mime]
    mask_png = storage.read("mask", label.mask_sha256)
    entries[f"images/{stem}{ext}"] = storage.path("image", media.sha256, ext)
    entries[f"labels/{stem}.png"] = storage.path("mask", label.mask_sha256)
    pred = label.prediction
    items.append({
        "image": f"images/{stem}{ext}", "label": f"labels/{stem}.png", "media_id": media.id,
        "flight_id": media.flight_id, "filename": media.filename, "width": media.width, "height": media.height,
        "image_sha256": media.sha256, "label_sha256": hashlib.sha256(mask_png).hexdigest(),
        "label_id": label.id, "label_version": label.version, "author": label.author,
        "reviewer": label.reviewer, "created_at": label.created_at.isoformat(),
        "changed_share": round(label.changed_share, 6),
        "model": None if pred is None else {"prediction_id": pred.id, "name": pred.model_name,
                                            "version": pred.model_version, "sha256": pred.model_sha256,
                                            "model_version_id": pred.model_version_id},
    } | ({"frame": video_runs.frame_facts(session, media)} if media.kind == video_runs.FRAME_KIND else {}))
    images.append({"id": n, "file_name": f"images/{stem}{ext}", "width": media.width, "height": media.height})
    ids = label_service.read_mask(storage, label.mask_sha256)
    for cid in sorted(int(v) for v in np.unique(ids) if v != IGNORE_INDEX):
        m = ids == cid
        annotations += 1
        coco.write(b"\n" if annotations == 1 else b",\n")
        _write_annotation(coco, {"id": annotations, "image_id": n, "category_id": cid, "iscrowd": 1,
                                 "area": int(m.sum()), "bbox": _bbox(m)}, m)
    return annotations
