"""What a video run leaves besides its frames: its files under ``<files>/video_runs/<prediction id>/``
(annotated.mp4, shares.csv, shares.json of the latest finished run) and a frame's ``remembered`` layer."""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import cv2
from sqlalchemy.orm import Session

from app import models
from app.maps.images import read_png
from app.maps.previews import snap_size
from app.ml.processing import fit_longest
from app.risk import render
from app.services.errors import Conflict, NotFound
from app.services.video.runs import FRAME_KIND, latest_run, newest_frame
from app.storage import Storage
from app.video.segments import CSV_NAME, JSON_NAME, VIDEO_NAME
from app.vocabulary import JobStatus

RUNS_DIR = "video_runs"
OUTPUTS = {"annotated.mp4": (VIDEO_NAME, "video/mp4"), "shares.csv": (CSV_NAME, "text/csv"),
           "shares.json": (JSON_NAME, "application/json")}


def run_dir(storage: Storage, prediction_id: int) -> Path:
    return storage.root / RUNS_DIR / str(int(prediction_id))


def output_file(storage: Storage, session: Session, media: models.Media, name: str) -> tuple[Path, str]:
    """(path, MIME) of an output of the latest finished run (annotated.mp4, shares.csv, shares.json)."""
    found = latest_run(session, media)
    if found is None or found[0].status != JobStatus.DONE:
        state = found[0].status if found else "none"
        raise Conflict(f"media {media.id} has no finished video analysis ({state})")
    file_name, mime = OUTPUTS[name]
    path = run_dir(storage, found[0].id) / file_name
    if not path.is_file():
        raise NotFound(f"{name} of media {media.id} is missing")
    return path, mime


def remembered_layer(session: Session, storage: Storage, media: models.Media, size: int | None) -> bytes:
    """The ``remembered`` layer of a frame media: the remembered-risk levels of the newest run that sampled it
    (decided by that run's rule and table), colourised at ``size``; 409 for an upload or a run without memory."""
    frame = newest_frame(session, media) if media.kind == FRAME_KIND else None
    if frame is None:
        raise Conflict(f"media {media.id} is no sampled video frame: it has no remembered risk")
    if frame.remembered_sha256 is None:
        raise Conflict(f"media {media.id} has no remembered risk (its run had no memory)")
    return remembered_png(storage, frame.remembered_sha256, media.width, media.height, snap_size(media, size))


@lru_cache(maxsize=48)
def remembered_png(storage: Storage, sha: str, width: int, height: int, size: int | None) -> bytes:
    """Colourised remembered-risk levels of a frame (computed with the run's table), at ``size``."""
    levels = read_png(storage, "mask", sha)
    if size is not None:
        levels = cv2.resize(levels, fit_longest(width, height, size), interpolation=cv2.INTER_NEAREST)
    return render.encode_png(render.colorize_levels(levels))
