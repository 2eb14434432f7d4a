"""Videos in the web app: probe and store uploads, queue analysis runs, run them in the worker, cancel, resume;
the sampled frames as media.

A video is a Media row (``kind='video'``, ``media.video`` = the probe: codec, size, fps, frame count,
duration) whose file is ``video/<sha256><ext>``; its poster (frame 0) is stored as the preview pyramid so
the gallery shows it like an image. An analysis run is a Prediction row (status, model provenance) with a
VideoRun row (sampling and memory options, risk table, summary) and a Job of kind ``video``.

The worker runs :func:`app.video.pipeline.process_video` into ``<files>/video_runs/<prediction id>/`` and, as
each sampled frame finishes, stores it (:func:`_store_frame`): the frame is a Media of kind ``frame`` in the
video's flight (its JPEG ``images/<sha>.jpg`` and previews; :func:`frame_media` gets or makes the one media of
that video frame, unique in the database on (``video_media_id``, ``frame_index``), whichever run sampled it),
the run's class mask, confidence and probabilities are a finished Prediction of that media, and the run's
temporal facts (position, time, raw and remembered shares, remembered levels, alignment) a Frame row. So the
ordinary media endpoints (image, layers, data, labels, the viewer and the mask editor) serve every frame, plus
its ``remembered`` layer (:func:`remembered_layer`), and a run's frames appear while it is still going. A
reprocess that samples the same frame again adds a prediction to the same media, so its corrections stay.

Cancel (``jobs.cancel``): a queued job is cancelled at once; a running one is marked ``cancelling`` and the
pipeline stops before its next frame (its finished frames stay); one whose worker died is cancelled by
``jobs.cancel_abandoned``.
Resume: a job left running by a stopped server is re-queued at start-up, one whose worker died by a live
worker's sweep (``jobs.requeue_interrupted``, app/jobs/celery_tasks.py); the run then continues with
``resume_from`` = the frames already in the database, and the pipeline reuses its committed segments. A server
shutdown while a video runs stops it before the next frame and puts it back in the queue the same way.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from contextlib import closing
from dataclasses import fields
from functools import lru_cache
from pathlib import Path, PurePosixPath

import cv2
import numpy as np
from sqlalchemy import func, select
from sqlalchemy.dialects.postgresql import insert as pg_insert
from sqlalchemy.dialects.sqlite import insert as sqlite_insert
from sqlalchemy.orm import Session, selectinload, sessionmaker

from app import models
from app.config import Settings
from app.risk import render
from app.risk.decision import default_rule
from app.risk.maps import class_shares
from app.schemas import VideoOptions
from app.services import jobs, risk_tables
from app.services.errors import Conflict, Invalid, NotFound
from app.services.ground import media_scale
from app.services.layers import encode_probs
from app.services.previews import make_previews, snap_size
from app.storage import Storage
from app.video.memory import RiskMemory
from app.video.pipeline import CSV_NAME, JSON_NAME, VIDEO_NAME, process_video
from app.video.probe import VideoError, VideoInfo, is_video_name, probe_video
from app.video.sampling import iter_frames, sample_times
from app.vocabulary import ACTIVE, JobKind, JobStatus, MediaKind

__all__ = ["VideoError", "is_video_name"]

MIMES = {".mp4": "video/mp4", ".m4v": "video/mp4", ".mov": "video/quicktime", ".avi": "video/x-msvideo",
         ".mkv": "video/x-matroska", ".webm": "video/webm"}
RUNS_DIR = "video_runs"
OUTPUTS = {"annotated.mp4": (VIDEO_NAME, "video/mp4"), "shares.csv": (CSV_NAME, "text/csv"),
           "shares.json": (JSON_NAME, "application/json")}

FRAME_JPEG_QUALITY = 88
FRAME_KIND = MediaKind.FRAME
"""``Media.kind`` of a sampled video frame (not an upload: app.services.media.LISTED leaves it out)."""
FRAME_MIME = "image/jpeg"


def _audit(session: Session, actor: str | None, action: str, object_type: str, object_id: object,
           before: object = None, after: object = None) -> None:
    """An audit event in the caller's transaction (app.services.audit, issue 5)."""
    from app.services import audit

    audit.record(session, actor=actor or "system", action=action, object_type=object_type, object_id=object_id,
                 before=before, after=after)


# --- upload -------------------------------------------------------------------------------------------------

def video_info(storage: Storage, media: models.Media) -> VideoInfo:
    """The stored probe of a video media, pointing at its stored file."""
    data = dict(media.video or {})
    path = video_path(storage, media)
    names = {f.name for f in fields(VideoInfo)}
    return VideoInfo(**{k: v for k, v in data.items() if k in names and k != "path"}, path=str(path))


def video_path(storage: Storage, media: models.Media) -> Path:
    return storage.path("video", media.sha256, (media.video or {}).get("ext", ".mp4"))


def store_upload(session: Session, storage: Storage, settings: Settings, flight: models.Flight, filename: str,
                 data: bytes, options: VideoOptions | None = None, actor: str | None = None) -> models.Media:
    """Probe ``data`` (raises :class:`VideoError` naming the problem; nothing is stored then), store the file
    and its poster, add the Media row and a queued analysis run (not committed: the upload commits)."""

    ext = Path(filename).suffix.lower()
    if len(data) > settings.max_upload_bytes:
        raise VideoError(f"{filename}: larger than the upload limit of {settings.max_upload_bytes / 1e6:.1f} MB")
    if not data:
        raise VideoError(f"{filename}: the file is empty")
    tmp_dir = storage.root / "tmp"
    tmp_dir.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=tmp_dir, prefix=".upload-", suffix=ext)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        try:
            info = probe_video(tmp, settings.max_video_seconds, max_pixels=settings.max_pixels)
            with closing(iter_frames(tmp, [0])) as it:
                _, _, poster = next(it)
        except VideoError as exc:  # messages name the temp file: name the upload instead
            raise VideoError(str(exc).replace(Path(tmp).name, filename)) from None
        except StopIteration:
            raise VideoError(f"{filename}: the first frame cannot be decoded") from None
        options = options or VideoOptions()
        _check_options(info, options, filename)
        sha = storage.put("video", data, ext=ext)
    finally:
        Path(tmp).unlink(missing_ok=True)
    mime = MIMES.get(ext, "video/mp4")
    probe = {k: v for k, v in info.to_dict().items() if k != "path"} | {"ext": ext}
    media = models.Media(
        flight=flight, kind=MediaKind.VIDEO, filename=filename, mime=mime, width=info.width, height=info.height,
        size_bytes=len(data), sha256=sha, preview_sizes=make_previews(storage, sha, poster, mime), video=probe,
    )
    session.add(media)
    session.flush()
    enqueue(session, storage, media, options, actor=actor, commit=False)
    return media


def _check_options(info: VideoInfo, options: VideoOptions, name: str) -> int:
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
        total = _check_options(video_info(storage, media), options, media.filename)
    except VideoError as exc:
        raise Invalid(str(exc)) from None
    table = risk_tables.resolve(session, options.table)
    pred = models.Prediction(media=media, status=JobStatus.QUEUED)
    run = models.VideoRun(prediction=pred, media_id=media.id, risk_table_id=table.id, rate_fps=options.rate_fps,
                          start_s=options.start_s, end_s=options.end_s, window=options.window, decay=options.decay,
                          total_frames=total)
    job = models.Job(kind=JobKind.VIDEO, media=media, prediction=pred, stage=JobStatus.QUEUED, params={"actor": actor})
    session.add_all([pred, run, job])
    session.flush()
    _audit(session, actor, "video.process", "media", media.id, after=f"prediction {pred.id}")
    if commit:
        session.commit()
    return job


def run_dir(storage: Storage, prediction_id: int) -> Path:
    return storage.root / RUNS_DIR / str(int(prediction_id))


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


def _store_frame(session: Session, storage: Storage, job: models.Job, fr, card, model_version_id: int | None
                 ) -> None:
    """One finished frame of the run: its media (made on first use), the run's prediction of it and the Frame
    row; a resumed run that redoes a frame after its last committed segment replaces that frame's facts and
    prediction files (same rows, so labels over them keep their parent)."""
    h, w = fr.rgb.shape[:2]
    jpeg = render.encode_jpeg(fr.rgb, FRAME_JPEG_QUALITY)
    image_sha = storage.put("image", jpeg, ext=".jpg")
    media = frame_media(session, job.media, fr.index, round(fr.t_s, 4), image_sha, len(jpeg), w, h,
                        make_previews(storage, image_sha, fr.rgb, FRAME_MIME))
    frame = session.scalars(select(models.Frame).where(models.Frame.prediction_id == job.prediction_id,
                                                       models.Frame.position == fr.position)).first()
    if frame is None:  # else a redone frame: the same position samples the same video frame, the same media
        pred = models.Prediction(media=media, status=JobStatus.DONE)
        frame = models.Frame(video_media_id=job.media_id, prediction_id=job.prediction_id, media=media,
                             frame_prediction=pred, position=fr.position)
        session.add_all([pred, frame])
    pred = frame.frame_prediction
    pred.model_name, pred.model_version, pred.model_sha256 = card.name, card.version, card.sha256
    pred.model_version_id, pred.finished_at = model_version_id, models.utcnow()
    pred.mask_sha256 = storage.put("mask", render.encode_png(fr.class_ids.astype(np.uint8), compression=6))
    pred.confidence_sha256 = storage.put("confidence", render.encode_png(render.quantize_confidence(fr.confidence), 6))
    pred.probs_sha256 = None if fr.probs is None else storage.put("probs", encode_probs(fr.probs))
    pred.class_shares = class_shares(fr.class_ids)
    pred.timings_ms = {k: round(v, 1) for k, v in fr.timings_ms.items()}
    frame.index, frame.t_s = fr.index, round(fr.t_s, 4)
    frame.remembered_sha256 = (None if fr.remembered is None
                               else storage.put("mask", render.encode_png(fr.remembered, 6)))
    frame.raw_shares, frame.raw_max = [round(v, 6) for v in fr.raw_shares], fr.raw_max
    frame.remembered_shares = None if fr.remembered_shares is None else [round(v, 6) for v in fr.remembered_shares]
    frame.remembered_max, frame.aligned, frame.inliers = fr.remembered_max, fr.aligned, fr.inliers
    frame.timings_ms = pred.timings_ms


def run(session: Session, storage: Storage, model, job: models.Job,
        session_factory: sessionmaker[Session] | None = None, stopping: Callable[[], bool] | None = None) -> None:
    """Do a claimed ``video`` job; raise on failure (the worker records it)."""
    if model.segmenter is None:
        raise RuntimeError(model.status)
    seg, media, pred = model.segmenter, job.media, job.prediction
    vr = session.get(models.VideoRun, pred.id)
    if vr is None:
        raise RuntimeError(f"prediction {pred.id} has no video run")
    table = risk_tables.as_table(risk_tables.get(session, vr.risk_table_id))
    resume_from = frames_done(session, pred.id)
    jobs.progress(session, job, job.progress, f"resuming after frame {resume_from}" if resume_from else "decoding")
    stopped = {"shutdown": False}

    def should_cancel() -> bool:
        if stopping is not None and stopping():
            stopped["shutdown"] = True
            return True
        if session_factory is None:
            return False
        with session_factory() as s:
            return jobs.cancelling(s, job)

    version_id = session.scalar(select(models.ModelVersion.id).where(models.ModelVersion.sha256 == seg.card.sha256))

    def on_frame(done: int, total: int, fr) -> None:
        _store_frame(session, storage, job, fr, seg.card, version_id)
        jobs.progress(session, job, 0.99 * done / max(total, 1), f"frame {done}/{total}")

    memory = RiskMemory(vr.window, vr.decay) if vr.window > 0 else None
    summary = process_video(video_path(storage, media), seg, table, run_dir(storage, pred.id), rate_fps=vr.rate_fps,
                            start_s=vr.start_s, end_s=vr.end_s, memory=memory, on_frame=on_frame,
                            should_cancel=should_cancel, resume_from=resume_from, info=video_info(storage, media),
                            scale=media_scale(media), rule=default_rule())
    pred.model_name, pred.model_version, pred.model_sha256 = seg.card.name, seg.card.version, seg.card.sha256
    pred.scale = summary["settings"]["scale"]
    if summary["status"] == JobStatus.CANCELLED:  # a shutdown's is picked up again at the next start
        vr.summary = summary
        jobs.stop(session, job, f"at frame {summary['done']}", shutdown=stopped["shutdown"])
        return
    shares = session.scalars(select(models.Prediction.class_shares)
                             .join(models.Frame, models.Frame.frame_prediction_id == models.Prediction.id)
                             .where(models.Frame.prediction_id == pred.id)).all()
    pred.class_shares = [float(v) for v in np.mean(np.array(shares), axis=0)] if shares else None
    proc = summary.get("processing", {})
    pred.timings_ms = {"frames": float(summary[JobStatus.DONE]), "seconds": proc.get("total_seconds"),
                       "frames_per_s": proc.get("frames_per_s")}
    vr.summary, vr.total_frames = summary, summary["total"]
    pred.domain = summary.get("domain")
    jobs.finish(session, job)


# --- reading ------------------------------------------------------------------------------------------------

def latest_run(session: Session, media: models.Media) -> tuple[models.Prediction, models.VideoRun] | None:
    row = session.execute(select(models.Prediction, models.VideoRun)
                          .join(models.VideoRun, models.VideoRun.prediction_id == models.Prediction.id)
                          .where(models.Prediction.media_id == media.id)
                          .order_by(models.Prediction.id.desc()).limit(1)).first()
    return None if row is None else (row[0], row[1])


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
    levels = cv2.imdecode(np.frombuffer(storage.read("mask", sha), np.uint8), cv2.IMREAD_UNCHANGED)
    if size is not None:
        scale = size / max(width, height)
        levels = cv2.resize(levels, (max(1, round(width * scale)), max(1, round(height * scale))),
                            interpolation=cv2.INTER_NEAREST)
    return render.encode_png(render.colorize_levels(levels))
