"""Background jobs: :func:`run_job` (claim the oldest queued job, run it, record a failure) and the embedded
:class:`Worker`, one thread in the server that runs it, woken on new jobs, polling as a fallback.

Inference runs here, never on a request. onnxruntime and the numpy/OpenCV post-processing release
the GIL for their heavy parts, so a thread keeps the event loop responsive (tests/web measure it).
Jobs left running by a previous process are re-queued when the worker starts. ``groundrisk worker``
processes (``app.tasks``, GROUNDRISK_QUEUE=celery) run the same :func:`run_job`.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from datetime import datetime

from sqlalchemy.orm import Session, sessionmaker

from app.services import jobs, predictions, video
from app.services.predictions import ModelHandle
from app.storage import Storage

log = logging.getLogger(__name__)


class Worker:
    def __init__(self, session_factory: sessionmaker[Session], storage: Storage, model: ModelHandle,
                 poll_s: float = 2.0):
        self.session_factory, self.storage, self.model, self.poll_s = session_factory, storage, model, poll_s
        self._wake, self._stop = threading.Event(), threading.Event()
        self._thread = threading.Thread(target=self._loop, name="groundrisk-worker", daemon=True)

    def start(self) -> None:
        recover(self.session_factory)
        self._thread.start()

    def wake(self, *job_ids: int) -> None:
        """Tell the worker that jobs ``job_ids`` are queued (it runs the oldest queued job first anyway)."""
        self._wake.set()

    def stop(self, timeout: float = 30.0) -> None:
        self._stop.set()
        self._wake.set()
        self._thread.join(timeout)

    def _loop(self) -> None:
        while not self._stop.is_set():
            if not self.run_one():
                self._wake.wait(self.poll_s)
                self._wake.clear()

    def run_one(self) -> bool:
        """Run the oldest queued job, if any; returns whether there was one."""
        return run_job(self.session_factory, self.storage, self.model, self._stop.is_set) is not None


def recover(session_factory: sessionmaker[Session], stale_before: datetime | None = None) -> None:
    """At a worker's start: jobs a stopped process left running go back to the queue, and a cancel it left
    pending is completed; with ``stale_before`` (a Celery worker while others are alive, at start and in its
    sweep), only jobs whose heartbeat is older."""
    with session_factory() as session:
        if n := jobs.requeue_interrupted(session, stale_before):
            log.info("re-queued %d interrupted job(s)", n)
        if n := video.recover(session, stale_before):
            log.info("cancelled %d video job(s) whose cancel was pending", n)


def run_job(session_factory: sessionmaker[Session], storage: Storage, model: ModelHandle,
            stopping: Callable[[], bool] | None = None) -> int | None:
    """Claim the oldest queued job (``jobs.claim_next``: concurrent workers never get the same one) and run it;
    a failure is recorded on the job. ``stopping`` tells a video job that the process is shutting down (it
    goes back to the queue before its next frame). Returns the job's id, or None when nothing was queued."""
    with session_factory() as session:
        job = jobs.claim_next(session)
        if job is None:
            return None
        try:
            if job.kind == "video":
                video.run(session, storage, model, job, session_factory, stopping)
            else:
                predictions.run(session, storage, model, job)
        except Exception as exc:  # every failure is recorded on the job, shown and retryable
            session.rollback()
            log.warning("job %d failed: %s", job.id, exc)
            jobs.fail(session, job, str(exc) or type(exc).__name__)
        return job.id
