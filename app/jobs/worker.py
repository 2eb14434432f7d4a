"""The embedded worker and the loop every worker runs: :func:`run_job` (claim the next queued job, run it with
its kind's runner from the registry, record a failure) and :class:`Worker`: one thread per lane of :data:`LANES`
in the server (an image lane, a media lane for videos and images, a training lane for retraining), so an image
never waits behind a video and neither waits behind a retrain; woken on new jobs, polling as a fallback.

Inference and training run here, never on a request. onnxruntime, torch and the numpy/OpenCV post-processing
release the GIL for their heavy parts, so a thread keeps the event loop responsive (tests/web measure it).
Jobs left running by a previous process are re-queued when the worker starts. ``groundrisk worker``
processes (``app.jobs.celery_tasks``, GROUNDRISK_QUEUE=celery) run the same :func:`run_job`.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from datetime import datetime

from sqlalchemy.orm import Session, sessionmaker

from app.jobs.registry import Runtime, runner_for
from app.services import jobs

log = logging.getLogger(__name__)

LANES: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("images", jobs.IMAGE_KINDS), ("media", jobs.MEDIA_KINDS), ("training", jobs.TRAINING_KINDS))
"""The embedded worker's threads: one for image jobs only, one for videos (and images when free), one for
retraining (minutes to hours: it never holds up the others)."""


class Worker:
    """The embedded worker: one thread per lane of :data:`LANES`, each taking jobs in ``jobs.queue_order``."""

    def __init__(self, runtime: Runtime, poll_s: float = 2.0, lanes=LANES):
        self.runtime, self.poll_s = runtime, poll_s
        self._stop = threading.Event()
        self._wakes = [threading.Event() for _ in lanes]
        self._threads = [threading.Thread(target=self._loop, args=(kinds, wake), name=f"groundrisk-worker-{name}",
                                          daemon=True) for (name, kinds), wake in zip(lanes, self._wakes, strict=True)]

    def start(self) -> None:
        recover(self.runtime.session_factory)
        for thread in self._threads:
            thread.start()

    def wake(self, *job_ids: int) -> None:
        """Tell the lanes that jobs ``job_ids`` are queued (each takes the next job of its kinds anyway)."""
        for wake in self._wakes:
            wake.set()

    def stop(self, timeout: float = 30.0) -> None:
        """Stop the lanes: a running video stops before its next frame, a retrain at its next progress report
        (both go back to the queue); an image job finishes."""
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
        return run_job(self.runtime, self._stop.is_set, kinds) is not None


def recover(session_factory: sessionmaker[Session], stale_before: datetime | None = None) -> None:
    """At a worker's start: jobs a stopped process left running go back to the queue, and a cancel it left
    pending is completed; with ``stale_before`` (a Celery worker while others are alive, at start and in its
    sweep), only jobs whose heartbeat is older."""
    with session_factory() as session:
        if n := jobs.requeue_interrupted(session, stale_before):
            log.info("re-queued %d interrupted job(s)", n)
        if n := jobs.cancel_abandoned(session, stale_before):
            log.info("cancelled %d job(s) whose cancel was pending", n)


def run_job(runtime: Runtime, stopping: Callable[[], bool] | None = None,
            kinds: tuple[str, ...] | None = None) -> int | None:
    """Claim the next queued job of ``kinds`` (``jobs.claim_next``: concurrent workers never get the same one) and
    run it with its kind's runner (``registry.runner_for``; a kind without one fails its job); a failure is recorded
    on the job, unless the job was taken from this worker meanwhile (re-queued by another's sweep: its status may
    no longer become failed). ``stopping`` tells a long job (a video, a retrain) that the process is shutting down
    (it goes back to the queue at its next step). Returns the job's id, or None when nothing was queued."""
    with runtime.session_factory() as session:
        job = jobs.claim_next(session, kinds)
        if job is None:
            return None
        try:
            runner_for(job.kind)(session, job, runtime, stopping or (lambda: False))
        except Exception as exc:  # every failure is recorded on the job, shown and retryable
            session.rollback()
            log.warning("job %d failed: %s", job.id, exc)
            try:
                jobs.fail(session, job, str(exc) or type(exc).__name__)
            except jobs.InvalidTransition as refused:
                session.rollback()
                log.warning("job %d left as it is: %s", job.id, refused)
        return job.id
