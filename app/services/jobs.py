"""Job queue in the database: claim, progress, finish, fail, retry, and recovery after a restart or a
worker's death.

A running job's ``heartbeat_at`` is set when it is claimed and refreshed by every :func:`progress` (each stage
of an image job, each video frame), so a job whose heartbeat is older than :func:`heartbeat_cutoff` has lost its
worker: ``groundrisk worker`` processes re-queue such jobs while other workers are alive (app/tasks.py).
"""

from __future__ import annotations

from datetime import datetime, timedelta

from sqlalchemy import ColumnElement, func, select, update
from sqlalchemy.orm import Session

from app import models
from app.models import utcnow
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


def claim_next(session: Session) -> models.Job | None:
    """Mark the oldest queued job running and return it; concurrent workers never get the same job.

    The claim is one ``UPDATE ... RETURNING``: SQLite runs it under its write lock, PostgreSQL picks the row
    with ``FOR UPDATE SKIP LOCKED`` so workers pass over each other's rows instead of waiting or doubling up.
    """
    oldest = (select(models.Job.id).where(models.Job.status == "queued").order_by(models.Job.id).limit(1)
              .with_for_update(skip_locked=True).scalar_subquery())
    now = utcnow()
    job_id = session.scalar(
        update(models.Job).where(models.Job.id == oldest, models.Job.status == "queued")
        .values(status="running", progress=0.0, stage="starting", error=None, attempts=models.Job.attempts + 1,
                started_at=now, heartbeat_at=now, finished_at=None)
        .returning(models.Job.id).execution_options(synchronize_session=False))
    if job_id is None:
        session.commit()
        return None
    job = session.get(models.Job, job_id, populate_existing=True)
    job.prediction.status = "running"
    session.commit()
    return job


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
