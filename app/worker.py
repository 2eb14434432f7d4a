"""Background job runner: one thread with its own session, woken on new jobs, polling as a fallback.

Inference runs here, never on a request. onnxruntime and the numpy/OpenCV post-processing release
the GIL for their heavy parts, so a thread keeps the event loop responsive (tests/web measure it).
Jobs left running by a previous process are re-queued when the worker starts.
"""

from __future__ import annotations

import logging
import threading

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
        with self.session_factory() as session:
            if n := jobs.requeue_interrupted(session):
                log.info("re-queued %d interrupted job(s)", n)
            if n := video.recover(session):
                log.info("cancelled %d video job(s) whose cancel was pending", n)
        self._thread.start()

    def wake(self) -> None:
        """Tell the worker that new jobs are queued."""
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
        with self.session_factory() as session:
            job = jobs.claim_next(session)
            if job is None:
                return False
            try:
                if job.kind == "video":
                    video.run(session, self.storage, self.model, job, self.session_factory, self._stop.is_set)
                else:
                    predictions.run(session, self.storage, self.model, job)
            except Exception as exc:  # every failure is recorded on the job, shown and retryable
                session.rollback()
                log.warning("job %d failed: %s", job.id, exc)
                jobs.fail(session, job, str(exc) or type(exc).__name__)
            return True
