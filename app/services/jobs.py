"""Job queue in the database: claim, progress, finish, fail, retry, cancel, and recovery after a restart or a
worker's death.

The Job owns its status: every change goes through :func:`transition_where` (one job: :func:`transition`), which
allows only the moves of :data:`TRANSITIONS`, writes them as one guarded ``UPDATE`` (so a concurrent change, a
cancel or another worker's sweep, is never overwritten) and mirrors the status on the job's prediction.

Jobs of kind 'predict' and 'video' work on a media and mirror their status on its prediction; a 'retrain' job
has neither (``job.params`` holds its options, ``job.result`` what it made): every function here works on both.

A running job's ``heartbeat_at`` is set when it is claimed and refreshed by every :func:`progress` (each stage
of an image job, each video frame), so a job whose heartbeat is older than :func:`heartbeat_cutoff` has lost its
worker: ``groundrisk worker`` processes re-queue such jobs while other workers are alive
(app/jobs/celery_tasks.py).
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from datetime import datetime, timedelta

from sqlalchemy import ColumnElement, case, event, func, select, update
from sqlalchemy.exc import OperationalError
from sqlalchemy.orm import Session, sessionmaker
from sqlalchemy.orm.attributes import set_committed_value
from sqlalchemy.orm.util import identity_key
from sqlalchemy.sql import ClauseElement

from app import models
from app.models import utcnow
from app.services.errors import Conflict, NotFound
from app.vocabulary import JobStatus


def get(session: Session, job_id: int) -> models.Job:
    job = session.get(models.Job, job_id)
    if job is None:
        raise NotFound(f"job {job_id} not found")
    return job


TRANSITIONS: dict[JobStatus, frozenset[JobStatus]] = {
    JobStatus.QUEUED: frozenset({JobStatus.RUNNING, JobStatus.CANCELLED}),
    JobStatus.RUNNING: frozenset({JobStatus.DONE, JobStatus.FAILED, JobStatus.CANCELLING, JobStatus.CANCELLED,
                                  JobStatus.QUEUED}),
    JobStatus.CANCELLING: frozenset({JobStatus.CANCELLED, JobStatus.DONE, JobStatus.FAILED}),
    JobStatus.FAILED: frozenset({JobStatus.QUEUED}),
    JobStatus.DONE: frozenset(),
    JobStatus.CANCELLED: frozenset(),
}
"""Status -> the statuses a job may move to. queued: claimed (running) or cancelled; running: done, failed, a
cancel asked (cancelling), stopped on a cancel (cancelled), or back to the queue (its process shut down, or its
worker died); cancelling: cancelled by its runner's next step (or, its worker dead, by the recovery), or done or
failed when its runner got there first; failed: back to the queue (retry); done and cancelled are final."""

ENDED = (JobStatus.DONE, JobStatus.FAILED, JobStatus.CANCELLED)
"""The statuses that end a job (they set ``finished_at``)."""


class InvalidTransition(Conflict):
    """A status change that :data:`TRANSITIONS` does not allow, or a job that another process moved meanwhile."""


def sources(to: JobStatus) -> tuple[JobStatus, ...]:
    """The statuses a job may reach ``to`` from."""
    return tuple(status for status in JobStatus if to in TRANSITIONS[status])


def transition_where(session: Session, to: JobStatus, where: ColumnElement[bool], *,
                     frm: JobStatus | tuple[JobStatus, ...] | None = None, stage: str | None = None,
                     error: str | None = None, **values) -> list[tuple[int, int | None]]:
    """The one writer of job statuses: the jobs matching ``where`` whose status is one of ``frm`` (default: every
    status :data:`TRANSITIONS` lets move to ``to``) move to ``to`` in one guarded ``UPDATE ... RETURNING``, so a job
    that another session moved meanwhile is left alone. Sets ``stage`` (default: the status word), ``error``
    (required for 'failed', cleared otherwise), ``finished_at`` (now for :data:`ENDED`, cleared for 'queued' and
    'running') and the other columns in ``values``; their predictions get the same status, error and finished_at;
    the session's copies of the rows are updated. Returns the (job id, prediction id) of the jobs moved; the
    caller commits. Raises :class:`InvalidTransition` when a status of ``frm`` may not move to ``to``."""
    frm = sources(to) if frm is None else (frm,) if isinstance(frm, str) else frm
    if refused := [status for status in frm if to not in TRANSITIONS[status]]:
        raise InvalidTransition(f"a {refused[0]} job cannot become {to}")
    if to == JobStatus.FAILED and not error:
        raise ValueError("a failed job needs its error")
    values |= {"status": to, "stage": (stage or to)[:STAGE_CHARS], "error": error}
    if to in ENDED:
        values["finished_at"] = utcnow()
    elif to in (JobStatus.QUEUED, JobStatus.RUNNING):
        values["finished_at"] = None
    rows = [tuple(row) for row in session.execute(
        update(models.Job).where(where, models.Job.status.in_(frm)).values(**values)
        .returning(models.Job.id, models.Job.prediction_id).execution_options(synchronize_session=False))]
    mirrored = {k: v for k, v in values.items() if k in ("status", "error", "finished_at")}
    predictions = [prediction_id for _, prediction_id in rows if prediction_id is not None]
    if predictions:
        session.execute(update(models.Prediction).where(models.Prediction.id.in_(predictions)).values(**mirrored)
                        .execution_options(synchronize_session=False))
    _sync(session, models.Job, [job_id for job_id, _ in rows], values)
    _sync(session, models.Prediction, predictions, mirrored)
    return rows


def transition(session: Session, job: models.Job, to: JobStatus, *,
               frm: JobStatus | tuple[JobStatus, ...] | None = None, stage: str | None = None,
               error: str | None = None, **values) -> None:
    """Move ``job`` to ``to`` (:func:`transition_where` on its row; the caller commits). Raises
    :class:`InvalidTransition` when its status, as the database has it now, may not move there (or is not
    ``frm``)."""
    if transition_where(session, to, models.Job.id == job.id, frm=frm, stage=stage, error=error, **values):
        return
    now = session.scalar(select(models.Job.status).where(models.Job.id == job.id))
    if now is None:
        raise InvalidTransition(f"job {job.id} no longer exists; it cannot become {to}")
    set_committed_value(job, "status", now)
    if frm is not None and to in TRANSITIONS.get(now, ()):  # allowed, but not from ``frm``: it changed meanwhile
        raise InvalidTransition(f"job {job.id} is {now}, not {' or '.join((frm,) if isinstance(frm, str) else frm)}; "
                                f"it was not made {to}")
    raise InvalidTransition(f"job {job.id} is {now}; a {now} job cannot become {to}")


def _sync(session: Session, model: type, ids: list[int], values: dict) -> None:
    """The session's copies of rows ``ids`` take ``values`` (as loaded, not as changes to write; a SQL expression's
    column is reloaded on its next read)."""
    for row_id in ids:
        if (row := session.identity_map.get(identity_key(model, row_id))) is None:
            continue
        for name, value in values.items():
            if isinstance(value, ClauseElement):
                session.expire(row, [name])
            else:
                set_committed_value(row, name, value)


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
    rows = transition_where(session, JobStatus.QUEUED, abandoned(JobStatus.RUNNING, stale_before),
                            frm=JobStatus.RUNNING, progress=0.0, stage="requeued after its worker stopped")
    session.commit()
    return len(rows)


def cancel_abandoned(session: Session, stale_before: datetime | None = None) -> int:
    """A cancel left pending by a stopped server or a dead worker is completed (its job is cancelled); with
    ``stale_before``, only where the job's heartbeat is older (:func:`abandoned`). One guarded ``UPDATE``, like
    :func:`requeue_interrupted`: a job whose worker is still alive stops at its next step itself."""
    rows = transition_where(session, JobStatus.CANCELLED, abandoned(JobStatus.CANCELLING, stale_before),
                            frm=JobStatus.CANCELLING)
    session.commit()
    return len(rows)


def queued_ids(session: Session) -> list[int]:
    """Ids of the queued jobs, oldest first."""
    return list(session.scalars(select(models.Job.id).where(models.Job.status == JobStatus.QUEUED)
                                .order_by(models.Job.id)))


def queue_order(session: Session, kinds: tuple[str, ...] | None = None, limit: int | None = None) -> list[int]:
    """Queued job ids (of ``kinds``; None: all) in the order workers take them: round robin over who asked and
    flights (the n-th queued job of every (user, flight) before the (n+1)-th of any), oldest first within a
    round. So one user's 300 images do not hold up another user's one, in the same flight or another, and one
    flight's do not hold up another flight's. A job of no media (a retrain) is a flight of its own."""
    flight = func.coalesce(models.Media.flight_id, -models.Job.id)  # flight ids are positive
    asked_by = func.coalesce(models.Job.params["actor"].as_string(), "")
    rank = func.row_number().over(partition_by=(asked_by, flight), order_by=models.Job.id).label("rank")
    ranked = select(models.Job.id, rank).outerjoin(models.Media, models.Media.id == models.Job.media_id) \
        .where(models.Job.status == JobStatus.QUEUED)
    if kinds is not None:
        ranked = ranked.where(models.Job.kind.in_(kinds))
    sub = ranked.subquery()
    return list(session.scalars(select(sub.c.id).order_by(sub.c.rank, sub.c.id).limit(limit)))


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
        pick = (select(models.Job.id).where(models.Job.id.in_(candidates), models.Job.status == JobStatus.QUEUED)
                .order_by(in_order).limit(1).with_for_update(skip_locked=True).scalar_subquery())
        now = utcnow()
        moved = transition_where(session, JobStatus.RUNNING, models.Job.id == pick, frm=JobStatus.QUEUED,
                                 progress=0.0, stage="starting", attempts=models.Job.attempts + 1, started_at=now,
                                 heartbeat_at=now)
        if moved:
            job = session.get(models.Job, moved[0][0], populate_existing=True)
            session.commit()
            return job
        session.commit()  # every candidate was taken meanwhile: look again
    return None


CLAIM_CANDIDATES = 8
STAGE_CHARS = 64
"""The width of ``job.stage``."""


@contextmanager
def keep_alive(session: Session, job: models.Job, every_s: float = 60.0) -> Iterator[None]:
    """Refresh a running job's heartbeat from a side thread (its own connection) every ``every_s`` seconds while
    the block runs, for long steps that report no progress (a retrain's validation, export and evaluation), so
    other workers' sweeps do not take the job for abandoned."""
    stop, bind, job_id = threading.Event(), session.get_bind(), job.id

    def beat() -> None:
        while not stop.wait(every_s):
            try:
                with Session(bind) as s:
                    s.execute(update(models.Job).where(models.Job.id == job_id, models.Job.status == JobStatus.RUNNING)
                              .values(heartbeat_at=utcnow()))
                    s.commit()
            except OperationalError as exc:  # the database was busy: the next beat tries again
                logging.getLogger(__name__).warning("heartbeat of job %d skipped: %s", job_id, exc)

    thread = threading.Thread(target=beat, name=f"groundrisk-heartbeat-{job_id}", daemon=True)
    thread.start()
    try:
        yield
    finally:
        stop.set()
        thread.join(every_s + 5)


def progress(session: Session, job: models.Job, fraction: float, stage: str) -> None:
    """Record how far a running job is; also its heartbeat (the worker is alive)."""
    job.progress, job.stage, job.heartbeat_at = round(fraction, 3), stage[:STAGE_CHARS], utcnow()
    session.commit()


def finish(session: Session, job: models.Job, result: dict | None = None) -> None:
    """The job is done (``result``: what it made, kept on the job)."""
    transition(session, job, JobStatus.DONE, progress=1.0, **({"result": result} if result is not None else {}))
    session.commit()


def fail(session: Session, job: models.Job, error: str) -> None:
    transition(session, job, JobStatus.FAILED, error=error)
    session.commit()


def stop(session: Session, job: models.Job, stage: str, *, shutdown: bool) -> None:
    """A runner stopped ``job`` before its end: back to the queue when its process is shutting down (and the job
    still running: the next start goes on with it), else (a cancel) cancelled."""
    if shutdown:
        try:
            transition(session, job, JobStatus.QUEUED, frm=JobStatus.RUNNING, stage=f"interrupted {stage}")
            session.commit()
            return
        except InvalidTransition:  # a cancel was asked meanwhile: it ends cancelled
            pass
    transition(session, job, JobStatus.CANCELLED, stage=f"cancelled {stage}")
    session.commit()


def cancelling(session: Session, job: models.Job) -> bool:
    """Whether a cancel of the running ``job`` was asked for (read from the database, not the session's copy)."""
    return session.scalar(select(models.Job.status).where(models.Job.id == job.id)) == JobStatus.CANCELLING


_WAKE = "groundrisk.wake"
"""The ``session.info`` key of the ids of the jobs a session queued, told to the queue once it commits."""


def enqueue(session: Session, kind: str, *, media: models.Media | None = None,
            prediction: models.Prediction | None = None, params: dict | None = None) -> models.Job:
    """The one way a job is created: a queued job of ``kind`` (app.services.job_kinds) on ``media`` and its
    ``prediction`` (none for a retrain) with ``params`` (its options and who asked), added and flushed; the queue
    is told once the session commits (:func:`wake_on_commit`). The caller commits."""
    job = models.Job(kind=kind, media=media, prediction=prediction, stage=JobStatus.QUEUED, params=params)
    session.add(job)
    session.flush()
    wake_on_commit(session, job.id)
    return job


def wake_on_commit(session: Session, *job_ids: int) -> None:
    """Tell the queue that jobs ``job_ids`` are queued once ``session`` commits (a rollback forgets them)."""
    session.info.setdefault(_WAKE, []).extend(job_ids)


def wake_after_commit(factory: sessionmaker[Session], wake: Callable[..., None]) -> None:
    """Sessions of ``factory`` call ``wake(*job ids)`` with the jobs they queued once their transaction commits
    (the server's queue: app/jobs/queue.py)."""

    def committed(session: Session) -> None:
        if job_ids := session.info.pop(_WAKE, None):
            wake(*job_ids)

    def rolled_back(session: Session, transaction) -> None:
        if transaction.parent is None:  # the whole transaction, not a savepoint
            session.info.pop(_WAKE, None)

    event.listen(factory, "after_commit", committed)
    event.listen(factory, "after_soft_rollback", rolled_back)
