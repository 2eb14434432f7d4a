"""The embedded worker and the loop every worker runs: :func:`run_job` (claim the next queued job, run it with
its kind's runner (``app.services.job_kinds``), record a failure) and :class:`Worker`: one thread per lane of
:data:`LANES` (derived from the job kinds' specs) in the server (an image lane, a media lane for videos and
images, a training lane for retraining), so an image never waits behind a video and neither waits behind a
retrain; woken on new jobs, polling as a fallback.

Inference and training run here, never on a request. onnxruntime, torch and the numpy/OpenCV post-processing
release the GIL for their heavy parts, so a thread keeps the event loop responsive (tests/web measure it).
Jobs left running by a previous process are re-queued when the worker starts. ``groundrisk worker``
processes (``app.jobs.celery_tasks``, GROUNDRISK_QUEUE=celery) run the same :func:`run_job`.

A lane survives any exception of its loop (the database locked or away, a failure that could not be recorded):
it is logged, the lane backs off (doubling up to :data:`MAX_BACKOFF_S`) and goes on. A lane whose thread ended
anyway (a ``BaseException``) is started again by :meth:`Worker.health` (``GET /healthz``) and :meth:`Worker.wake`;
``/healthz`` reports each lane's liveness.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from datetime import datetime

from sqlalchemy.orm import Session, sessionmaker

from app.services import job_kinds, jobs
from app.services.job_kinds import LANES, Runtime

log = logging.getLogger(__name__)

MAX_BACKOFF_S = 30.0
"""The longest pause of a lane after repeated errors of its loop."""


class _Lane:
    """One lane's thread, its wake-up event and what ``/healthz`` reports of it."""

    def __init__(self, name: str, kinds: tuple[str, ...] | None):
        self.name, self.kinds = name, kinds
        self.wake = threading.Event()
        self.thread: threading.Thread | None = None
        self.restarts = self.errors = 0
        self.last_error: str | None = None

    def report(self) -> dict:
        return {"name": self.name, "alive": self.thread is not None and self.thread.is_alive(),
                "restarts": self.restarts, "errors": self.errors, "last_error": self.last_error}


class Worker:
    """The embedded worker: one thread per lane of :data:`LANES`, each taking jobs in ``jobs.queue_order``."""

    def __init__(self, runtime: Runtime, poll_s: float = 2.0, lanes=LANES):
        self.runtime, self.poll_s = runtime, poll_s
        self._stop = threading.Event()
        self._lanes = [_Lane(name, kinds) for name, kinds in lanes]
        self._started = False
        self._guard = threading.Lock()

    def start(self) -> None:
        recover(self.runtime.session_factory)
        self._started = True
        self._revive()

    def _revive(self) -> None:
        """Start each lane whose thread is not running (all of them at :meth:`start`; later, one that died)."""
        if not self._started or self._stop.is_set():
            return
        with self._guard:
            for lane in self._lanes:
                if lane.thread is not None and lane.thread.is_alive():
                    continue
                if lane.thread is not None:
                    lane.restarts += 1
                    log.error("worker lane %s had stopped: started again", lane.name)
                lane.thread = threading.Thread(target=self._loop, args=(lane,), name=f"groundrisk-worker-{lane.name}",
                                               daemon=True)
                lane.thread.start()

    def health(self) -> dict:
        """Each lane's liveness (a dead lane is started again first): ``{"ok": all alive, "lanes": [...]}``."""
        self._revive()
        lanes = [lane.report() for lane in self._lanes]
        return {"ok": self._started and all(lane["alive"] for lane in lanes), "lanes": lanes}

    def wake(self, *job_ids: int) -> None:
        """Tell the lanes that jobs ``job_ids`` are queued (each takes the next job of its kinds anyway)."""
        self._revive()
        for lane in self._lanes:
            lane.wake.set()

    def stop(self, timeout: float = 30.0) -> None:
        """Stop the lanes: a running video stops before its next frame, a retrain at its next progress report
        (both go back to the queue); an image job finishes."""
        self._stop.set()
        self.wake()
        for lane in self._lanes:
            if lane.thread is not None:
                lane.thread.join(timeout)

    def _loop(self, lane: _Lane) -> None:
        backoff = 0.0
        while not self._stop.is_set():
            try:
                ran = self.run_one(lane.kinds)
                backoff = 0.0
            except Exception as exc:  # noqa: BLE001 (a lane must outlive any error: the database locked, away)
                backoff = min(MAX_BACKOFF_S, max(self.poll_s / 4, backoff * 2))
                lane.errors, lane.last_error = lane.errors + 1, f"{type(exc).__name__}: {exc}"[:300]
                log.exception("worker lane %s: %s (again in %.1f s)", lane.name, exc, backoff)
                self._stop.wait(backoff)
                continue
            if not ran:
                lane.wake.wait(self.poll_s)
                lane.wake.clear()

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
    run it with its kind's runner (``job_kinds.spec``; a kind without one fails its job); a failure is recorded
    on the job, unless the job was taken from this worker meanwhile (re-queued by another's sweep: its status may
    no longer become failed). ``stopping`` tells a long job (a video, a retrain) that the process is shutting down
    (it goes back to the queue at its next step). Returns the job's id, or None when nothing was queued."""
    with runtime.session_factory() as session:
        job = jobs.claim_next(session, kinds)
        if job is None:
            return None
        try:
            job_kinds.spec(job.kind).run(session, job, runtime, stopping or (lambda: False))
        except Exception as exc:  # every failure is recorded on the job, shown and retryable
            session.rollback()
            log.warning("job %d failed: %s", job.id, exc)
            try:
                jobs.fail(session, job, str(exc) or type(exc).__name__)
            except jobs.InvalidTransition as refused:
                session.rollback()
                log.warning("job %d left as it is: %s", job.id, refused)
        return job.id
