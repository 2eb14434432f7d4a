"""The job kinds, each declared once (:data:`SPECS`: its runner, the worker lanes that run it, whether it can be
cancelled, who may start it), and what depends on a job's kind: the lanes (:data:`LANES`), :data:`CANCELLABLE`,
:data:`STARTED_BY`, the one public shape of a job (:func:`public`, with its place in its lane's queue), cancel
and retry.

A job is created with ``jobs.enqueue`` (app.services.jobs), which tells the server's queue once the session
commits; the embedded worker and Celery workers run it with ``spec(job.kind).run`` (app/jobs/worker.py).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from sqlalchemy import select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session, sessionmaker

from app import models
from app.config import Settings
from app.policy import POLICY
from app.schemas import JobPublic
from app.services import audit, jobs, orthomosaics, predictions, retraining
from app.services.errors import Conflict, Forbidden
from app.services.predictions import ModelHandle
from app.services.video import execution as video_execution
from app.storage import Storage
from app.vocabulary import JobKind, JobStatus


@dataclass(frozen=True)
class Runtime:
    """What job runners use besides their job: the server's settings, database, files and loaded model, and in a
    ``groundrisk worker`` the fan-out of an ortho job's windows to the Celery workers (``orthomosaics.FanOut``)."""

    settings: Settings
    session_factory: sessionmaker[Session]
    storage: Storage
    model: ModelHandle
    fan_out: orthomosaics.FanOut | None = None


Runner = Callable[[Session, models.Job, Runtime, Callable[[], bool]], None]
"""``runner(session, claimed job, runtime, stopping)``: does the job and finishes it (``jobs.finish``), or stops it
(``jobs.stop``: a cancel, or ``stopping()`` true: the process shuts down); raises on failure."""


@dataclass(frozen=True)
class JobSpec:
    """One job kind. ``lanes``: the embedded worker's lanes that run it, its own (the narrowest, whose queue its
    ``queue_position`` counts) first; ``started_by``: the roles that may start one, and so cancel or retry it
    (None: whoever may call the route that queues it)."""

    kind: str
    run: Runner
    lanes: tuple[str, ...]
    cancellable: bool = False
    started_by: tuple[str, ...] | None = None


def _predict(session: Session, job: models.Job, rt: Runtime, stopping: Callable[[], bool]) -> None:
    predictions.run(session, rt.storage, rt.model, job)


def _video(session: Session, job: models.Job, rt: Runtime, stopping: Callable[[], bool]) -> None:
    video_execution.run(session, rt.storage, rt.model, job, rt.session_factory, stopping, rt.settings.max_pixels)


def _ortho(session: Session, job: models.Job, rt: Runtime, stopping: Callable[[], bool]) -> None:
    orthomosaics.run(session, rt.storage, rt.settings, rt.model, job, stopping, rt.fan_out)


def _retrain(session: Session, job: models.Job, rt: Runtime, stopping: Callable[[], bool]) -> None:
    retraining.run(session, rt.storage, rt.settings, job, stopping)


SPECS = (
    JobSpec(JobKind.PREDICT, _predict, lanes=("images", "media")),
    JobSpec(JobKind.VIDEO, _video, lanes=("media",), cancellable=True),
    JobSpec(JobKind.ORTHO, _ortho, lanes=("media",), cancellable=True),
    JobSpec(JobKind.RETRAIN, _retrain, lanes=("training",), cancellable=True,
            started_by=POLICY[("POST", "/api/models/retrain")]),
)
"""Every job kind: segment one image (``predict``: the image lane, and the media lane when it is free), analyse
a video frame by frame (``video``: cancellable and resumable), run an orthomosaic window by window into COGs
(``ortho``: the media lane, cancellable at a window), fine-tune the active model on accepted labels and
register the result (``retrain``: a lane of its own, minutes to hours; cancellable, resumable from its
checkpoint; started by the roles of its route)."""


def index(specs: tuple[JobSpec, ...]) -> dict[str, JobSpec]:
    """kind -> spec; a kind declared twice is refused."""
    out: dict[str, JobSpec] = {}
    for one in specs:
        if one.kind in out:
            raise ValueError(f"job kind {one.kind!r} already has a runner ({out[one.kind].run.__qualname__})")
        out[one.kind] = one
    return out


KINDS = index(SPECS)

LANES: tuple[tuple[str, tuple[str, ...]], ...] = tuple(
    (lane, tuple(s.kind for s in SPECS if lane in s.lanes)) for lane in ("images", "media", "training"))
"""The embedded worker's threads and the kinds each runs: one for image jobs only, one for videos (and images
when free), one for retraining (minutes to hours: it never holds up the others)."""

CANCELLABLE = tuple(s.kind for s in SPECS if s.cancellable)
"""The kinds whose runner stops at its next step when its job is 'cancelling'."""

STARTED_BY = {s.kind: s.started_by for s in SPECS if s.started_by is not None}
"""Kinds only some roles may start; only those roles may cancel or retry a job of that kind."""


class UnknownKind(LookupError):
    """A job of a kind no spec declares (a row written by a newer version, or by hand): that job fails."""


def spec(kind: str) -> JobSpec:
    """The spec of ``kind``; :class:`UnknownKind` (which fails the job, not the worker) when there is none."""
    try:
        return KINDS[kind]
    except KeyError:
        raise UnknownKind(f"no runner for job kind {kind!r} (known: {', '.join(sorted(KINDS))})") from None


def lane_kinds(lane: str) -> tuple[str, ...]:
    """The kinds that lane ``lane`` runs."""
    return dict(LANES)[lane]


def queue_positions(session: Session) -> dict[int, int]:
    """For every queued job, how many queued jobs its own lane (its spec's first) takes before it."""
    kinds = dict(session.execute(select(models.Job.id, models.Job.kind)
                                 .where(models.Job.status == JobStatus.QUEUED)).all())
    positions: dict[int, int] = {}
    for lane, lane_has in LANES:
        positions |= {job_id: i for i, job_id in enumerate(jobs.queue_order(session, lane_has))
                      if (own := KINDS.get(kinds.get(job_id, ""))) is not None and own.lanes[0] == lane}
    return positions


def public(session: Session, job: models.Job) -> JobPublic:
    """The job as the API shows it (the jobs routes, retry, cancel, a retrain's state, a video's timeline); a
    queued one with its place in its lane."""
    out = JobPublic.model_validate(job)
    if job.status == JobStatus.QUEUED:
        out.queue_position = queue_positions(session).get(job.id)
    return out


def _may_steer(job: models.Job, role: str | None, what: str) -> None:
    allowed = STARTED_BY.get(job.kind)
    if role is not None and allowed is not None and role not in allowed:
        raise Forbidden(f"a {job.kind} job is {what} by {' or '.join(allowed)} only (the roles that start one)")


def cancel(session: Session, job_id: int, *, actor: str = "system", role: str | None = None) -> models.Job:
    """Cancel a job of a :data:`CANCELLABLE` kind: a queued one at once, a running one at its runner's next step
    (a video's next frame, a retrain's next iteration), which then ends it 'cancelled'. ``role``: the caller's,
    checked against :data:`STARTED_BY`."""
    job = jobs.get(session, job_id)
    _may_steer(job, role, "cancelled")
    if job.kind not in CANCELLABLE:
        raise Conflict(f"job {job_id} is a {job.kind} job; only {' and '.join(CANCELLABLE)} jobs can be cancelled")
    before = job.status
    if job.status == JobStatus.QUEUED:
        jobs.transition(session, job, JobStatus.CANCELLED, frm=JobStatus.QUEUED)
    elif job.status == JobStatus.RUNNING:
        jobs.transition(session, job, JobStatus.CANCELLING, frm=JobStatus.RUNNING, stage="cancel requested")
    elif job.status != JobStatus.CANCELLING:
        raise Conflict(f"job {job_id} is {job.status}; only queued or running jobs can be cancelled")
    audit.record(session, actor=actor, action="job.cancel", object_type="job", object_id=job.id,
                 before=before, after=job.status)
    session.commit()
    return job


def retry(session: Session, job_id: int, *, actor: str = "system", role: str | None = None) -> models.Job:
    """Put a failed job back in the queue (its prediction too; the queue is told once it commits); a retrain only
    while no other is active, and only by the roles of :data:`STARTED_BY`."""
    job = jobs.get(session, job_id)
    _may_steer(job, role, "retried")
    if job.status != JobStatus.FAILED:
        raise Conflict(f"job {job_id} is {job.status}; only failed jobs can be retried")
    try:
        jobs.transition(session, job, JobStatus.QUEUED, frm=JobStatus.FAILED, progress=0.0, stage="queued for retry")
        audit.record(session, actor=actor, action="job.retry", object_type="job", object_id=job.id,
                     before=JobStatus.FAILED, after=JobStatus.QUEUED)
        jobs.wake_on_commit(session, job.id)
        session.commit()
    except IntegrityError:  # ix_job_one_active_retrain: another retrain is queued or running
        session.rollback()
        raise Conflict(f"job {job_id}: another {job.kind} job is queued or running") from None
    return job


def retrain_state(session: Session, job: models.Job | None) -> dict:
    """A retrain job as GET/POST /api/models/retrain show it: ``state`` (its status; ``idle`` without a job),
    ``model_version`` when done, ``error`` when failed, and the ``job`` itself (:func:`public`)."""
    if job is None:
        return {"state": "idle"}
    out: dict = {"state": job.status, "job": public(session, job).model_dump(mode="json")}
    if job.status == JobStatus.DONE:
        out["model_version"] = (job.result or {}).get("model_version")
    elif job.status == JobStatus.FAILED:
        out["error"] = job.error
    return out
