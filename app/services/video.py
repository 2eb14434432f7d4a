"""Videos in the web app: probe and store uploads, queue analysis runs, run them in the worker, cancel, resume.

A video is a Media row (``kind='video'``, ``media.video`` = the probe: codec, size, fps, frame count,
duration) whose file is ``video/<sha256><ext>``; its poster (frame 0) is stored as the preview pyramid so
the gallery shows it like an image. An analysis run is a Prediction row (status, model provenance) with a
VideoRun row (sampling and memory options, risk table, summary) and a Job of kind ``video``.

The worker runs :func:`app.video.pipeline.process_video` into ``<files>/video_runs/<prediction id>/`` and,
as each sampled frame finishes, stores it as a Frame row with content-addressed files (the frame JPEG and
its previews, class mask, confidence, remembered-risk levels), so the image layer endpoints work per frame
(``/api/frames/{id}/...``) and a run's frames appear while it is still going.

Cancel (``jobs.cancel``): a queued job is cancelled at once; a running one is marked ``cancelling`` and the
pipeline stops before its next frame (its finished frames stay); one whose worker died is cancelled by
``jobs.cancel_abandoned``.
Resume: a job left running by a stopped server is re-queued at start-up, one whose worker died by a live
worker's sweep (``jobs.requeue_interrupted``, app/tasks.py); the run then continues with ``resume_from`` = the
frames already in the database, and the pipeline reuses its committed segments. A server shutdown while a
video runs stops it before the next frame and puts it back in the queue the same way.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from contextlib import closing
from dataclasses import fields
from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np
from sqlalchemy import delete, func, select
from sqlalchemy.orm import Session, sessionmaker

from app import models
from app.config import Settings
from app.risk import render
from app.risk.buffers import NONE as NO_BUFFERS
from app.risk.buffers import SafetyBuffers
from app.risk.decision import ARGMAX, DecisionRule, default_rule
from app.risk.maps import class_shares
from app.schemas import VideoOptions
from app.services import jobs, risk_tables
from app.services.errors import Conflict, Invalid, NotFound
from app.services.ground import buffer_radii, media_scale
from app.services.layers import RULED, LayerKey, encode_probs
from app.services.previews import make_previews, snap_size
from app.storage import Storage
from app.video.memory import RiskMemory
from app.video.pipeline import CSV_NAME, JSON_NAME, VIDEO_NAME, process_video
from app.video.probe import VideoError, VideoInfo, is_video_name, probe_video
from app.video.sampling import iter_frames, sample_times
from app.vocabulary import ACTIVE, JobStatus

__all__ = ["VideoError", "is_video_name"]

MIMES = {".mp4": "video/mp4", ".m4v": "video/mp4", ".mov": "video/quicktime", ".avi": "video/x-msvideo",
         ".mkv": "video/x-matroska", ".webm": "video/webm"}
RUNS_DIR = "video_runs"
OUTPUTS = {"annotated.mp4": (VIDEO_NAME, "video/mp4"), "shares.csv": (CSV_NAME, "text/csv"),
           "shares.json": (JSON_NAME, "application/json")}

FRAME_JPEG_QUALITY = 88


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
        flight=flight, kind="video", filename=filename, mime=mime, width=info.width, height=info.height,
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
    job = models.Job(kind="video", media=media, prediction=pred, stage=JobStatus.QUEUED, params={"actor": actor})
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


def _store_frame(session: Session, storage: Storage, job: models.Job, fr) -> None:

    h, w = fr.rgb.shape[:2]
    image_sha = storage.put("image", render.encode_jpeg(fr.rgb, FRAME_JPEG_QUALITY), ext=".jpg")
    frame = models.Frame(
        media_id=job.media_id, prediction_id=job.prediction_id, position=fr.position, index=fr.index,
        t_s=round(fr.t_s, 4), width=w, height=h, image_sha256=image_sha,
        preview_sizes=make_previews(storage, image_sha, fr.rgb, "image/jpeg"),
        mask_sha256=storage.put("mask", render.encode_png(fr.class_ids.astype(np.uint8), compression=6)),
        confidence_sha256=storage.put("confidence", render.encode_png(render.quantize_confidence(fr.confidence), 6)),
        remembered_sha256=None if fr.remembered is None else storage.put("mask", render.encode_png(fr.remembered, 6)),
        probs_sha256=None if fr.probs is None else storage.put("probs", encode_probs(fr.probs)),
        class_shares=class_shares(fr.class_ids), raw_shares=[round(s, 6) for s in fr.raw_shares],
        raw_max=fr.raw_max, remembered_shares=None if fr.remembered_shares is None
        else [round(s, 6) for s in fr.remembered_shares], remembered_max=fr.remembered_max,
        aligned=fr.aligned, inliers=fr.inliers, timings_ms={k: round(v, 1) for k, v in fr.timings_ms.items()},
    )
    # a resumed run may redo frames after its last committed segment: replace them
    session.execute(delete(models.Frame).where(models.Frame.prediction_id == job.prediction_id,
                                               models.Frame.position == fr.position))
    session.add(frame)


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

    def on_frame(done: int, total: int, fr) -> None:
        _store_frame(session, storage, job, fr)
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
    shares = session.scalars(select(models.Frame.class_shares).where(models.Frame.prediction_id == pred.id)).all()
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
    return list(session.scalars(select(models.Frame).where(models.Frame.prediction_id == prediction_id)
                                .order_by(models.Frame.position)))


def get_frame(session: Session, frame_id: int) -> models.Frame:
    frame = session.get(models.Frame, frame_id)
    if frame is None:
        raise NotFound(f"frame {frame_id} not found")
    return frame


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


def frame_image(storage: Storage, frame: models.Frame, size: int | None) -> Path:
    level = snap_size(frame, size)
    if level is not None:
        return storage.path("preview", f"{frame.image_sha256}_{level}")
    return storage.path("image", frame.image_sha256, ".jpg")


def frame_key(session: Session, frame: models.Frame, levels: list[int], layer: str, size: int | None,
              buffers: SafetyBuffers = NO_BUFFERS, rule: DecisionRule = ARGMAX) -> LayerKey:
    """The layers.LayerKey of one frame's layer (rendered and cached by app.services.layers.render_png); the risk
    layers drawn under the decision ``rule`` (with the frame's stored probabilities; argmax for frames of runs
    that stored none) and grown by the safety ``buffers`` at the video's ground scale (its flight's)."""
    ruled = layer in RULED
    radii = buffer_radii(session.get(models.Media, frame.media_id), buffers) if ruled else ()
    probs_sha = frame.probs_sha256 if ruled and not rule.is_argmax else None
    return LayerKey(frame.mask_sha256, frame.confidence_sha256, frame.image_sha256, ".jpg", "image/jpeg",
                    frame.width, frame.height, tuple(levels), layer, snap_size(frame, size), probs_sha,
                    rule if probs_sha else ARGMAX, radii)


@lru_cache(maxsize=48)
def remembered_png(storage: Storage, sha: str, width: int, height: int, size: int | None) -> bytes:
    """Colourised remembered-risk levels of a frame (computed with the run's table), at ``size``."""
    levels = cv2.imdecode(np.frombuffer(storage.read("mask", sha), np.uint8), cv2.IMREAD_UNCHANGED)
    if size is not None:
        scale = size / max(width, height)
        levels = cv2.resize(levels, (max(1, round(width * scale)), max(1, round(height * scale))),
                            interpolation=cv2.INTER_NEAREST)
    return render.encode_png(render.colorize_levels(levels))
