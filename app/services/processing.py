"""(Re-)processing with the active model: an image gets a new prediction beside its earlier ones (queued as a job;
its labels stay, each names the prediction it corrected), a video a new analysis run (app.services.video.runs);
a flight's uploads all at once, those not yet made by the active model; a sampled video frame goes with its video.
"""

from __future__ import annotations

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from app import models
from app.schemas import VideoOptions
from app.services import audit, jobs
from app.services.errors import Conflict, Invalid
from app.services.media import latest_prediction, uploads
from app.services.video import runs as video_runs
from app.storage import Storage
from app.vocabulary import ACTIVE, JobKind, JobStatus, MediaKind


def queue_prediction(session: Session, media: models.Media, actor: str | None) -> models.Job:
    """A queued prediction of an image (an orthomosaic's: an ortho job) and its job (flushed, not committed:
    ``jobs.enqueue``)."""
    prediction = models.Prediction(media=media, status=JobStatus.QUEUED)
    session.add(prediction)
    kind = JobKind.ORTHO if media.kind == MediaKind.ORTHO else JobKind.PREDICT
    return jobs.enqueue(session, kind, media=media, prediction=prediction, params={"actor": actor})


def _busy(session: Session, media: models.Media) -> bool:
    return bool(session.scalar(select(func.count()).select_from(models.Job)
                               .where(models.Job.media_id == media.id, models.Job.status.in_(ACTIVE))))


def reprocess_image(session: Session, media: models.Media, actor: str | None, commit: bool = True) -> models.Job:
    """Queue a new prediction of image ``media`` by the model active when it runs; 409 while one is queued or
    running. Audited (``media.process``)."""
    if _busy(session, media):
        raise Conflict(f"media {media.id} already has a prediction queued or running")
    job = queue_prediction(session, media, actor)
    session.flush()
    audit.record(session, actor=actor or "system", action="media.process", object_type="media", object_id=media.id,
                 before=f"prediction {p.id}" if (p := _previous(media, job)) else None,
                 after=f"prediction {job.prediction_id}")
    if commit:
        session.commit()
    return job


def _previous(media: models.Media, job: models.Job) -> models.Prediction | None:
    earlier = [p for p in media.predictions if p.id != job.prediction_id]
    return earlier[-1] if earlier else None


def process(session: Session, storage: Storage, media: models.Media, options: VideoOptions | None,
            actor: str | None) -> models.Job:
    """POST /api/media/{id}/process: a video's new run with ``options`` (default: the defaults), an image's new
    prediction (no options); a frame is refused (422, re-process its video)."""
    if media.kind == MediaKind.FRAME:
        raise Invalid(f"media {media.id} is a sampled video frame: re-process its video (media "
                      f"{media.video_media_id}) instead")
    if media.kind == MediaKind.VIDEO:
        return video_runs.enqueue(session, storage, media, options or VideoOptions(), actor=actor)
    if options is not None and options.model_fields_set:
        raise Invalid(f"media {media.id} is an image: it takes no sampling options")
    return reprocess_image(session, media, actor)


def _last_options(session: Session, media: models.Media) -> VideoOptions:
    found = video_runs.latest_run(session, media)
    if found is None:
        return VideoOptions()
    run = found[1]
    return VideoOptions(rate_fps=run.rate_fps, start_s=run.start_s, end_s=run.end_s, window=run.window,
                        decay=run.decay, table=run.risk_table_id)


def reprocess_flight(session: Session, storage: Storage, flight: models.Flight, model_sha256: str | None,
                     actor: str | None) -> dict:
    """Queue every upload of ``flight`` whose latest prediction was not made by the active model (``model_sha256``)
    again: images a new prediction, videos a new run with their latest run's options. Skipped: those the active
    model made (``current``), those with a job queued or running (``busy``). One commit."""
    if model_sha256 is None:
        raise Conflict("no model is installed: nothing can be re-processed")
    out: dict[str, list[int]] = {"queued": [], "current": [], "busy": []}
    job_ids: list[int] = []
    for media in uploads(session, flight.id):
        pred = latest_prediction(media)
        if _busy(session, media):
            out["busy"].append(media.id)
        elif pred is not None and pred.status == JobStatus.DONE and pred.model_sha256 == model_sha256:
            out["current"].append(media.id)
        else:
            job = (video_runs.enqueue(session, storage, media, _last_options(session, media), actor=actor, commit=False)
                   if media.kind == MediaKind.VIDEO else reprocess_image(session, media, actor, commit=False))
            out["queued"].append(media.id)
            job_ids.append(job.id)
    session.commit()
    return out | {"jobs": job_ids}
