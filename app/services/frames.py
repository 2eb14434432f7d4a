"""Video frames as correctable images. A sampled frame opened for correction gets an image-like Media row
(``kind='frame'``, in the video's flight) whose file is the frame's JPEG and whose one finished Prediction
holds the frame's class mask and confidence: the same content-addressed files, nothing is copied. The viewer,
the mask editor and every label endpoint (versions with lineage, 409 merge, submit, review), the label export
and retraining then treat the frame like an uploaded image, with the same code.

``media.video`` of a frame media says which frame it is: the video (``video_media_id``, ``video_filename``),
the analysis run it was opened in (``prediction_id``), the frame's ``position`` among that run's sampled
frames, its ``index`` in the video and its time ``t_s``. A frame media belongs to the video frame (video and
index), not to the run: when the video is reprocessed, a run that samples the same frame again shows the same
correction at its new position, and corrections of frames the new run does not sample stay listed, detached.
Its file name carries the video's media id, the frame index and the time
(``<video>_media<ID>_frame<INDEX>_t<SECONDS>s.jpg``), and so does its name in the label export.
"""

from __future__ import annotations

import threading
from pathlib import PurePosixPath

from sqlalchemy import select
from sqlalchemy.orm import Session

from app import models
from app.services import audit, labels
from app.services.errors import Conflict
from app.services.media import FRAME_KIND
from app.services.video import ACTIVE
from app.storage import Storage

FRAME_MIME = "image/jpeg"
_lock = threading.Lock()  # one get-or-create at a time, so two clicks on a frame give one media


def _of_video(video_media_id: int):
    return (models.Media.kind == FRAME_KIND,
            models.Media.video["video_media_id"].as_integer() == video_media_id)


def find(session: Session, frame: models.Frame) -> models.Media | None:
    """The frame's media, if it was opened for correction in this run or an earlier one (keyed by video and
    frame index: the same image, whichever run sampled it)."""
    return session.scalars(select(models.Media).where(
        *_of_video(frame.media_id), models.Media.video["index"].as_integer() == frame.index)
        .order_by(models.Media.id).limit(1)).first()


def filename(video: models.Media, frame: models.Frame) -> str:
    stem = PurePosixPath(video.filename).stem[:40]
    return f"{stem}_media{video.id}_frame{frame.index:06d}_t{frame.t_s:08.3f}s.jpg"


def open_for_correction(session: Session, storage: Storage, frame: models.Frame, *, actor: str) -> models.Media:
    """The frame's media, made on first use (audited); refused while the frame's analysis is still going."""
    with _lock:
        found = find(session, frame)
        if found is not None:
            return found
        run = session.get(models.Prediction, frame.prediction_id)
        if run.status in ACTIVE:
            raise Conflict(f"the analysis of frame {frame.id} is {run.status}; correct its frames once it is done")
        video = session.get(models.Media, frame.media_id)
        row = models.Media(
            flight_id=video.flight_id, kind=FRAME_KIND, filename=filename(video, frame), mime=FRAME_MIME,
            width=frame.width, height=frame.height,
            size_bytes=storage.path("image", frame.image_sha256, ".jpg").stat().st_size,
            sha256=frame.image_sha256, preview_sizes=list(frame.preview_sizes), altitude_m=video.altitude_m,
            camera=video.camera, focal_length_mm=video.focal_length_mm, taken_at=video.taken_at,
            video={"video_media_id": video.id, "video_filename": video.filename, "prediction_id": run.id,
                   "frame_id": frame.id, "position": frame.position, "index": frame.index, "t_s": frame.t_s},
        )
        pred = models.Prediction(
            media=row, status="done", model_name=run.model_name, model_version=run.model_version,
            model_sha256=run.model_sha256, model_version_id=run.model_version_id, mask_sha256=frame.mask_sha256,
            confidence_sha256=frame.confidence_sha256, class_shares=frame.class_shares,
            timings_ms=frame.timings_ms, finished_at=run.finished_at or frame.created_at,
        )
        session.add_all([row, pred])
        session.flush()
        audit.record(session, actor=actor, action="frame.open", object_type="media", object_id=row.id,
                     before=f"frame {frame.id} of media {video.id}", after=f"prediction {pred.id}")
        session.commit()
        return row


def corrections(session: Session, video_media_id: int, run_frames: list[models.Frame]) -> list[dict]:
    """Every frame of the video opened for correction, in any run: media id, frame index and time, newest label
    version and state, and ``position`` among ``run_frames`` (the shown run's frames) where that run sampled
    the same frame, else None (``detached``: a frame an earlier run sampled; its labels stay)."""
    positions = {f.index: f.position for f in run_frames}
    out, seen = [], set()
    for row in session.scalars(select(models.Media).where(*_of_video(video_media_id)).order_by(models.Media.id)):
        head = labels.head(session, row.id)
        index = row.video["index"]
        position = positions.get(index) if index not in seen else None  # a second media of one frame: detached
        seen.add(index)
        out.append({"position": position, "detached": position is None, "media_id": row.id, "index": index,
                    "t_s": row.video["t_s"], "filename": row.filename,
                    "label_version": head.version if head else None, "label_status": head.status if head else None})
    return out
