"""Background jobs: :func:`run_job` (claim the next queued job, run it, record a failure) and the embedded
:class:`Worker`: two threads in the server (an image lane and a lane for any job, so an image never waits
behind a video), woken on new jobs, polling as a fallback.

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


LANES: tuple[tuple[str, tuple[str, ...] | None], ...] = (("images", jobs.IMAGE_KINDS), ("any", None))
"""The embedded worker's threads: one for image jobs only, one for any job (videos, and images when free)."""


class Worker:
    """The embedded worker: one thread per lane of :data:`LANES`, each taking jobs in ``jobs.queue_order``."""

    def __init__(self, session_factory: sessionmaker[Session], storage: Storage, model: ModelHandle,
                 poll_s: float = 2.0, lanes=LANES):
        self.session_factory, self.storage, self.model, self.poll_s = session_factory, storage, model, poll_s
        self._stop = threading.Event()
        self._wakes = [threading.Event() for _ in lanes]
        self._threads = [threading.Thread(target=self._loop, args=(kinds, wake), name=f"groundrisk-worker-{name}",
                                          daemon=True) for (name, kinds), wake in zip(lanes, self._wakes, strict=True)]

    def start(self) -> None:
        recover(self.session_factory)
        for thread in self._threads:
            thread.start()

    def wake(self, *job_ids: int) -> None:
        """Tell the lanes that jobs ``job_ids`` are queued (each takes the next job of its kinds anyway)."""
        for wake in self._wakes:
            wake.set()

    def stop(self, timeout: float = 30.0) -> None:
        self._stop.set()
        self.wake()
        for thread in self._threads:
            thread.join(timeout)

    def _loop(self, kinds: tuple[str, ...] | None, wake: threading.Event) -> None:
        while not self._stop.is_set():
            if not self.run_one(kinds):
                wake.wait(self.poll_s)
                wake.clear()

    def run_one(self, kinds: tuple[str, ...] | None = None) -> bool:
        """Run the next queued job (of ``kinds``), if any; returns whether there was one."""
        return run_job(self.session_factory, self.storage, self.model, self._stop.is_set, kinds) is not None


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
            stopping: Callable[[], bool] | None = None, kinds: tuple[str, ...] | None = None) -> int | None:
    """Claim the next queued job of ``kinds`` (``jobs.claim_next``: concurrent workers never get the same one) and
    run it; a failure is recorded on the job. ``stopping`` tells a video job that the process is shutting down
    (it goes back to the queue before its next frame). Returns the job's id, or None when nothing was queued."""
    with session_factory() as session:
        job = jobs.claim_next(session, kinds)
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
