"""The server's job queue (``AppState.worker``): the embedded :class:`~app.jobs.worker.Worker`
(``GROUNDRISK_QUEUE=embedded``, the default) or the sender of Celery messages
(:class:`~app.jobs.celery_tasks.CeleryQueue`, ``GROUNDRISK_QUEUE=celery``), woken with the ids of new jobs once
the session that queued them commits (``jobs.enqueue``, ``jobs.wake_after_commit``): routes never call it."""

from __future__ import annotations

from typing import Protocol

from sqlalchemy.orm import Session, sessionmaker

from app.config import Settings
from app.jobs.celery_tasks import TEMP_GRACE_S, CeleryQueue
from app.jobs.worker import Worker
from app.services import jobs
from app.services.job_kinds import Runtime
from app.services.predictions import ModelHandle
from app.storage import Storage


class JobQueue(Protocol):
    """What the server holds as ``AppState.worker``: told when jobs are queued."""

    def start(self) -> None: ...

    def wake(self, *job_ids: int) -> None: ...

    def stop(self, timeout: float = 30.0) -> None: ...

    def health(self) -> dict | None: ...


def make_queue(settings: Settings, session_factory: sessionmaker[Session], storage: Storage,
               model: ModelHandle) -> JobQueue:
    """The server's job queue for ``settings.queue``, told of the jobs that sessions of ``session_factory``
    queue once they commit."""
    queue = CeleryQueue(settings.broker_url) if settings.queue == "celery" else \
        Worker(Runtime(settings, session_factory, storage, model))
    jobs.wake_after_commit(session_factory, queue.wake)
    return queue


def temp_grace_s(settings: Settings) -> float:
    """How old a temp file must be for the server's start-up sweep to delete it (with workers elsewhere, younger
    ones may be in use)."""
    return TEMP_GRACE_S if settings.queue == "celery" else 0.0
