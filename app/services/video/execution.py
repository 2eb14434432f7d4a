"""A claimed ``video`` job, done in the worker: the run through the pipeline, each finished frame stored.

The worker runs :func:`app.video.pipeline.process_video` into the run's directory
(app.services.video.outputs.run_dir) and, as each sampled frame finishes, stores it (:func:`_store_frame`):
its JPEG ``images/<sha>.jpg`` and previews as the frame's media (app.services.video.runs.frame_media), the run's
class mask, confidence and probabilities as a finished Prediction of that media, and the run's temporal facts
(position, time, raw and remembered shares, remembered levels, alignment) as a Frame row.

Cancel (``jobs.cancel``): a queued job is cancelled at once; a running one is marked ``cancelling`` and the
pipeline stops before its next frame (its finished frames stay); one whose worker died is cancelled by
``jobs.cancel_abandoned``.
Resume: a job left running by a stopped server is re-queued at start-up, one whose worker died by a live
worker's sweep (``jobs.requeue_interrupted``, app/jobs/celery_tasks.py); the run then continues with
``resume_from`` = the frames already in the database, and the pipeline reuses its committed segments. A server
shutdown while a video runs stops it before the next frame and puts it back in the queue the same way.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker

from app import models
from app.maps.ground import media_scale
from app.maps.layers import encode_probs
from app.maps.previews import make_previews
from app.risk import render
from app.risk.decision import default_rule
from app.risk.maps import class_shares
from app.services import jobs, risk_tables
from app.services.video.outputs import run_dir
from app.services.video.runs import FRAME_MIME, frame_media, frames_done, video_info, video_path
from app.storage import Storage
from app.video.memory import RiskMemory
from app.video.pipeline import process_video
from app.vocabulary import JobStatus

FRAME_JPEG_QUALITY = 88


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
        session_factory: sessionmaker[Session] | None = None, stopping: Callable[[], bool] | None = None,
        max_pixels: int | None = None) -> None:
    """Do a claimed ``video`` job; raise on failure (the worker records it). ``max_pixels``: the largest frame
    (``settings.max_pixels``), checked on every decoded frame."""
    if model.segmenter is None:
        raise RuntimeError(model.status)
    seg, media, pred = model.segmenter, job.media, job.prediction
    vr = session.get(models.VideoRun, pred.id)
    if vr is None:
        raise RuntimeError(f"prediction {pred.id} has no video run")
    table = risk_tables.resolve(session, vr.risk_table_id)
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
                            scale=media_scale(media), rule=default_rule(), max_pixels=max_pixels)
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
