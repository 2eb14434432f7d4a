"""A video's analysis runs and their sampled frames as media: queue a run, read runs and frames.

A video is a Media row (``kind='video'``, ``media.video`` = the probe: codec, size, fps, frame count,
duration) whose file is ``video/<sha256><ext>`` (:func:`video_path`). An analysis run is a Prediction row
(status, model provenance) with a VideoRun row (sampling and memory options, risk table, summary) and a Job of
kind ``video`` (:func:`enqueue`; the job runs in app.services.video.execution).

Each sampled frame is a Media of kind ``frame`` in the video's flight: :func:`frame_media` gets or makes the
one media of that video frame, unique in the database on (``video_media_id``, ``frame_index``), whichever run
sampled it; a run's temporal facts of it are a Frame row (:func:`frames`, :func:`newest_frame`,
:func:`frame_facts`). So the ordinary media endpoints (image, layers, data, labels, the viewer and the mask
editor) serve every frame, and a run's frames appear while it is still going. A reprocess that samples the same
frame again adds a prediction to the same media, so its corrections stay.
"""

from __future__ import annotations

from dataclasses import fields
from pathlib import Path, PurePosixPath

from sqlalchemy import func, select
from sqlalchemy.dialects.postgresql import insert as pg_insert
from sqlalchemy.dialects.sqlite import insert as sqlite_insert
from sqlalchemy.orm import Session, selectinload

from app import models
from app.schemas import VideoOptions
from app.services import jobs, risk_tables
from app.services.errors import Conflict, Invalid, NotFound
from app.storage import Storage
from app.video.probe import VideoError, VideoInfo
from app.video.sampling import sample_times
from app.vocabulary import ACTIVE, JobKind, JobStatus, MediaKind

FRAME_KIND = MediaKind.FRAME
"""``Media.kind`` of a sampled video frame (not an upload: app.services.media.LISTED leaves it out)."""
FRAME_MIME = "image/jpeg"


def _audit(session: Session, actor: str | None, action: str, object_type: str, object_id: object,
           before: object = None, after: object = None) -> None:
    """An audit event in the caller's transaction (app.services.audit, issue 5)."""
    from app.services import audit

    audit.record(session, actor=actor or "system", action=action, object_type=object_type, object_id=object_id,
                 before=before, after=after)


def video_info(storage: Storage, media: models.Media) -> VideoInfo:
    """The stored probe of a video media, pointing at its stored file."""
    data = dict(media.video or {})
    path = video_path(storage, media)
    names = {f.name for f in fields(VideoInfo)}
    return VideoInfo(**{k: v for k, v in data.items() if k in names and k != "path"}, path=str(path))


def video_path(storage: Storage, media: models.Media) -> Path:
    return storage.path("video", media.sha256, (media.video or {}).get("ext", ".mp4"))


def check_options(info: VideoInfo, options: VideoOptions, name: str) -> int:
    """How many frames ``options`` sample from the video ``info``; :class:`VideoError` naming ``name`` if none."""
    try:
        return len(sample_times(info, options.rate_fps, options.start_s, options.end_s))
    except ValueError as exc:
        raise VideoError(f"{name}: {exc}") from None


# --- runs ---------------------------------------------------------------------------------------------------

def get_video(session: Session, media_id: int) -> models.Media:
    media = session.get(models.Media, media_id)
    if media is None:
        raise NotFound(f"media {media_id} not found")
    if media.kind != "video":
        raise Conflict(f"media {media_id} is an image, not a video")
    return media


def enqueue(session: Session, storage: Storage, media: models.Media, options: VideoOptions,
            actor: str | None = None, commit: bool = True) -> models.Job:
    """Queue a new analysis run of ``media`` with ``options``; refused while another run is active."""
    active = session.scalar(select(func.count()).select_from(models.Job).where(
        models.Job.media_id == media.id, models.Job.status.in_(ACTIVE)))
    if active:
        raise Conflict(f"media {media.id} already has an analysis queued or running; cancel it first")
    try:
        total = check_options(video_info(storage, media), options, media.filename)
    except VideoError as exc:
        raise Invalid(str(exc)) from None
    table = risk_tables.resolve(session, options.table)
    pred = models.Prediction(media=media, status=JobStatus.QUEUED)
    run = models.VideoRun(prediction=pred, media_id=media.id, risk_table_id=table.id, rate_fps=options.rate_fps,
                          start_s=options.start_s, end_s=options.end_s, window=options.window, decay=options.decay,
                          total_frames=total)
    session.add_all([pred, run])
    job = jobs.enqueue(session, JobKind.VIDEO, media=media, prediction=pred, params={"actor": actor})
    _audit(session, actor, "video.process", "media", media.id, after=f"prediction {pred.id}")
    if commit:
        session.commit()
    return job


def latest_run(session: Session, media: models.Media) -> tuple[models.Prediction, models.VideoRun] | None:
    row = session.execute(select(models.Prediction, models.VideoRun)
                          .join(models.VideoRun, models.VideoRun.prediction_id == models.Prediction.id)
                          .where(models.Prediction.media_id == media.id)
                          .order_by(models.Prediction.id.desc()).limit(1)).first()
    return None if row is None else (row[0], row[1])


# --- frames -------------------------------------------------------------------------------------------------

def shown_summary(summary: dict | None) -> dict | None:
    """A run's summary as the API shows it: without the server path of the video, which runs made before issue
    35 stored in ``summary.video.path``."""
    if not isinstance(summary, dict) or not isinstance(summary.get("video"), dict):
        return summary
    return {**summary, "video": {k: v for k, v in summary["video"].items() if k != "path"}}


def frames_done(session: Session, prediction_id: int) -> int:
    """How many frames of a run are stored, counted as the contiguous positions 0, 1, ..."""
    positions = session.scalars(select(models.Frame.position).where(models.Frame.prediction_id == prediction_id)
                                .order_by(models.Frame.position))
    n = 0
    for p in positions:
        if p != n:
            break
        n += 1
    return n


def frame_filename(video: models.Media, index: int, t_s: float) -> str:
    """A frame media's name: the video's name, media id, the frame index and time (the label export keeps it)."""
    stem = PurePosixPath(video.filename).stem[:40]
    return f"{stem}_media{video.id}_frame{index:06d}_t{t_s:08.3f}s.jpg"


def frame_media(session: Session, video: models.Media, index: int, t_s: float, image_sha: str, size_bytes: int,
                width: int, height: int, preview_sizes: list[int]) -> models.Media:
    """The media of frame ``index`` of ``video``, made on first use with the given image: one INSERT that
    does nothing where the frame already has its media (the unique pair in the database, so two processes
    storing the same frame at once make one media), then the row that is there. Not committed."""
    insert = {"postgresql": pg_insert, "sqlite": sqlite_insert}[session.get_bind().dialect.name]
    session.execute(insert(models.Media).values(
        flight_id=video.flight_id, kind=FRAME_KIND, filename=frame_filename(video, index, t_s), mime=FRAME_MIME,
        width=width, height=height, size_bytes=size_bytes, sha256=image_sha, preview_sizes=preview_sizes,
        altitude_m=video.altitude_m, camera=video.camera, focal_length_mm=video.focal_length_mm,
        taken_at=video.taken_at, video_media_id=video.id, frame_index=index, created_at=models.utcnow(),
    ).on_conflict_do_nothing(index_elements=["video_media_id", "frame_index"]))
    return session.scalars(select(models.Media).where(models.Media.video_media_id == video.id,
                                                      models.Media.frame_index == index)).one()


def frames(session: Session, prediction_id: int) -> list[models.Frame]:
    """A run's frames in order, with their media and predictions loaded."""
    return list(session.scalars(select(models.Frame).where(models.Frame.prediction_id == prediction_id)
                                .order_by(models.Frame.position)
                                .options(selectinload(models.Frame.media),
                                         selectinload(models.Frame.frame_prediction))))


def newest_frame(session: Session, media: models.Media) -> models.Frame | None:
    """The Frame row of a frame media in the newest run that sampled it (the run of its latest prediction)."""
    return session.scalars(select(models.Frame).where(models.Frame.media_id == media.id)
                           .order_by(models.Frame.frame_prediction_id.desc()).limit(1)).first()


def frame_title(session: Session, media: models.Media) -> str:
    """A frame media as people name it (issue 38): "<video name> @ mm:ss.ss", its time in the video (else its frame
    index); an upload: its file name."""
    facts = frame_facts(session, media)
    if facts is None:
        return media.filename
    video = facts["video_filename"] or f"video {facts['video_media_id']}"
    if facts["t_s"] is None:
        return f"{video} @ frame {facts['index']}"
    minutes, seconds = divmod(facts["t_s"], 60)
    return f"{video} @ {int(minutes):02d}:{seconds:05.2f}"


def frame_facts(session: Session, media: models.Media) -> dict | None:
    """Which frame a frame media is (None for an upload): its video (``video_media_id``, ``video_filename``), its
    ``index`` and time ``t_s``, and the newest run that sampled it (``prediction_id``, ``frame_id``,
    ``position``; None where no run does, a frame left by an earlier database's duplicate)."""
    if media.kind != FRAME_KIND:
        return None
    video = session.get(models.Media, media.video_media_id)
    frame = newest_frame(session, media)
    return {"video_media_id": media.video_media_id, "video_filename": video.filename if video else None,
            "index": media.frame_index, "t_s": frame.t_s if frame else None,
            "prediction_id": frame.prediction_id if frame else None, "frame_id": frame.id if frame else None,
            "position": frame.position if frame else None}
