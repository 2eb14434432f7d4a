"""Job queue in the database: claim, progress, finish, fail, retry, and recovery after a restart or a
worker's death.

A running job's ``heartbeat_at`` is set when it is claimed and refreshed by every :func:`progress` (each stage
of an image job, each video frame), so a job whose heartbeat is older than :func:`heartbeat_cutoff` has lost its
worker: ``groundrisk worker`` processes re-queue such jobs while other workers are alive (app/tasks.py).
"""

from __future__ import annotations

from datetime import datetime, timedelta

from sqlalchemy import ColumnElement, case, func, select, update
from sqlalchemy.orm import Session

from app import models
from app.models import utcnow
from app.schemas import JobPublic
from app.services import audit
from app.services.errors import Conflict, NotFound


def get(session: Session, job_id: int) -> models.Job:
    job = session.get(models.Job, job_id)
    if job is None:
        raise NotFound(f"job {job_id} not found")
    return job


def heartbeat_cutoff(stale_s: float) -> datetime:
    """The heartbeat before which a running job counts as abandoned, ``stale_s`` seconds ago."""
    return utcnow() - timedelta(seconds=stale_s)


def abandoned(status: str, stale_before: datetime | None) -> ColumnElement[bool]:
    """Jobs in ``status`` whose worker is gone: all of them (``stale_before`` None: no other worker is alive),
    else those whose heartbeat (or, claimed before it existed, start) is older than ``stale_before``."""
    condition = models.Job.status == status
    if stale_before is not None:
        condition &= func.coalesce(models.Job.heartbeat_at, models.Job.started_at) < stale_before
    return condition


def requeue_interrupted(session: Session, stale_before: datetime | None = None) -> int:
    """Jobs left 'running' by a stopped server or a dead worker go back to the queue (with ``stale_before``:
    only those whose heartbeat is older, see :func:`abandoned`); returns how many.

    One ``UPDATE ... RETURNING`` guarded by status and heartbeat: a job that a live worker refreshed meanwhile
    (PostgreSQL re-checks the condition on the locked row, SQLite runs it under its write lock) is left alone.
    """
    ids = list(session.scalars(
        update(models.Job).where(abandoned("running", stale_before))
        .values(status="queued", progress=0.0, stage="requeued after its worker stopped")
        .returning(models.Job.prediction_id).execution_options(synchronize_session=False)))
    session.execute(update(models.Prediction).where(models.Prediction.id.in_(ids)).values(status="queued"))
    session.commit()
    return len(ids)


def queued_ids(session: Session) -> list[int]:
    """Ids of the queued jobs, oldest first."""
    return list(session.scalars(select(models.Job.id).where(models.Job.status == "queued").order_by(models.Job.id)))


IMAGE_KINDS = ("predict",)
"""The kinds of the image lane: an embedded worker keeps one thread for them, so a video never holds up images."""


def queue_order(session: Session, kinds: tuple[str, ...] | None = None, limit: int | None = None) -> list[int]:
    """Queued job ids (of ``kinds``; None: all) in the order workers take them: round robin over flights (the
    n-th queued job of every flight before the (n+1)-th of any), oldest first within a round. So one flight's
    300 images do not hold up another flight's one."""
    rank = func.row_number().over(partition_by=models.Media.flight_id, order_by=models.Job.id).label("rank")
    ranked = select(models.Job.id, rank).join(models.Media, models.Media.id == models.Job.media_id) \
        .where(models.Job.status == "queued")
    if kinds is not None:
        ranked = ranked.where(models.Job.kind.in_(kinds))
    sub = ranked.subquery()
    return list(session.scalars(select(sub.c.id).order_by(sub.c.rank, sub.c.id).limit(limit)))


def queue_positions(session: Session) -> dict[int, int]:
    """For every queued job, how many queued jobs its lane takes before it (images: the image lane)."""
    images = {job_id: i for i, job_id in enumerate(queue_order(session, IMAGE_KINDS))}
    anything = {job_id: i for i, job_id in enumerate(queue_order(session))}
    return {job_id: images.get(job_id, pos) for job_id, pos in anything.items()}


def public(session: Session, job: models.Job) -> JobPublic:
    """The job as the API shows it; a queued one with its place in its lane."""
    out = JobPublic.model_validate(job)
    if job.status == "queued":
        out.queue_position = queue_positions(session).get(job.id)
    return out


def claim_next(session: Session, kinds: tuple[str, ...] | None = None) -> models.Job | None:
    """Mark the next queued job (of ``kinds``, in :func:`queue_order`) running and return it; concurrent
    workers never get the same job.

    The claim is one ``UPDATE ... RETURNING`` over the first few candidates in queue order: SQLite runs it under
    its write lock, PostgreSQL picks the row with ``FOR UPDATE SKIP LOCKED`` (not allowed beside the window
    function, hence the two steps) so workers pass over each other's rows instead of waiting or doubling up.
    """
    for _ in range(3):
        candidates = queue_order(session, kinds, limit=CLAIM_CANDIDATES)
        if not candidates:
            session.commit()
            return None
        in_order = case({job_id: i for i, job_id in enumerate(candidates)}, value=models.Job.id)
        pick = (select(models.Job.id).where(models.Job.id.in_(candidates), models.Job.status == "queued")
                .order_by(in_order).limit(1).with_for_update(skip_locked=True).scalar_subquery())
        now = utcnow()
        job_id = session.scalar(
            update(models.Job).where(models.Job.id == pick, models.Job.status == "queued")
            .values(status="running", progress=0.0, stage="starting", error=None, attempts=models.Job.attempts + 1,
                    started_at=now, heartbeat_at=now, finished_at=None)
            .returning(models.Job.id).execution_options(synchronize_session=False))
        if job_id is not None:
            job = session.get(models.Job, job_id, populate_existing=True)
            job.prediction.status = "running"
            session.commit()
            return job
        session.commit()  # every candidate was taken meanwhile: look again
    return None


CLAIM_CANDIDATES = 8


def progress(session: Session, job: models.Job, fraction: float, stage: str) -> None:
    """Record how far a running job is; also its heartbeat (the worker is alive)."""
    job.progress, job.stage, job.heartbeat_at = round(fraction, 3), stage, utcnow()
    session.commit()


def finish(session: Session, job: models.Job) -> None:
    job.status, job.progress, job.stage, job.finished_at = "done", 1.0, "done", utcnow()
    job.prediction.status, job.prediction.error, job.prediction.finished_at = "done", None, job.finished_at
    session.commit()


def fail(session: Session, job: models.Job, error: str) -> None:
    job.status, job.error, job.stage, job.finished_at = "failed", error, "failed", utcnow()
    job.prediction.status, job.prediction.error, job.prediction.finished_at = "failed", error, job.finished_at
    session.commit()


def retry(session: Session, job_id: int, *, actor: str = "system") -> models.Job:
    """Put a failed job back in the queue (its prediction too)."""
    job = get(session, job_id)
    if job.status != "failed":
        raise Conflict(f"job {job_id} is {job.status}; only failed jobs can be retried")
    job.status, job.progress, job.stage, job.error, job.finished_at = "queued", 0.0, "queued for retry", None, None
    job.prediction.status, job.prediction.error = "queued", None
    audit.record(session, actor=actor, action="job.retry", object_type="job", object_id=job.id,
                 before="failed", after="queued")
    session.commit()
    return job
