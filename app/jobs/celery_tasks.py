"""Jobs on Celery (``GROUNDRISK_QUEUE=celery``): ``groundrisk worker`` processes fed through a Redis broker
(:func:`run_worker`) and the server's side that sends them messages (:class:`CeleryQueue`); the other way is the
embedded thread worker (``app.jobs.worker``, ``GROUNDRISK_QUEUE=embedded``, the default).

Both run :func:`app.jobs.worker.run_job`. A worker runs media jobs (images, videos) in its Celery pool and retrain
jobs in a training lane of its own (a thread beside the pool, woken by every message and the sweep), so a retrain
of hours never holds up the pool, as in the embedded worker. The database row is the job's state and
``jobs.claim_next`` the only way to take a job, so a job never runs twice, however many workers there are. A
Celery message only says "a job is ready" (it carries the new job's id, for the logs): the worker that takes it
runs the oldest queued job, then the next, until none is left, like the embedded worker. So a message whose job
was cancelled or taken by another worker costs nothing, and one message is enough for any number of queued jobs;
the server sends one per new job so that idle workers start in parallel.

Lost messages (a broker restarted, or down while a job was created: the job stays queued and the server logs
it) are made good by the workers' sweep: at start, and every ``settings.sweep_s`` seconds (GROUNDRISK_SWEEP_S,
default 60) while the broker queue is empty, a worker sends a message for every queued job.

Recovery: a worker that starts while no other worker answers a ping does what the embedded worker does at
start (:func:`app.jobs.worker.recover`: jobs left running are re-queued, pending cancels completed). While other
workers are alive, at start and before each periodic sweep, it recovers only the jobs of dead workers: those
whose heartbeat (``job.heartbeat_at``, refreshed by each image job stage, each video frame and each retrain
progress report, see
``app.services.jobs``) is older than ``settings.stale_s`` (GROUNDRISK_STALE_S, default 300 s, far above the
longest gap between two heartbeats), so a live worker's job, however slow, is never taken from it; the sweep
then sends messages for them like for any queued job. The re-queue is one ``UPDATE`` guarded by status and
heartbeat and ``claim_next`` stays the only way to take a job, so a job still never runs on two workers at
once (unless its worker stalls for ``stale_s`` without dying). A worker told to stop (SIGTERM)
stops a running video before its next frame (a retrain at its next progress report), puts it back in the queue
and sends a message for it. Cancel is the database flag that ``video_execution.run`` checks before each frame and a
retrain at each progress report, whichever process runs it.

A worker also computes an orthomosaic's windows for ``groundrisk predict ORTHO.tif`` run with
GROUNDRISK_QUEUE=celery and for the ``ortho`` jobs of any worker (``app.jobs.orthomosaic_tasks``: one task per
window, on the same queue; the job computes windows too, so one worker of concurrency 1 never waits on itself).

Celery is imported only in this module's functions: a server with the embedded worker never imports it.
"""

from __future__ import annotations

import logging
import os
import threading
from typing import TYPE_CHECKING

from sqlalchemy.orm import Session, sessionmaker

from app import models
from app.config import Settings
from app.jobs import orthomosaic_tasks
from app.jobs.worker import recover, run_job
from app.services import jobs
from app.services.job_kinds import Runtime, lane_kinds
from app.services.predictions import ModelHandle
from app.storage import Storage
from app.vocabulary import JobStatus

if TYPE_CHECKING:
    from celery import Celery

log = logging.getLogger(__name__)

QUEUE = "groundrisk"
TASK = "groundrisk.job_ready"
PING_TIMEOUT_S = 1.0
TEMP_GRACE_S = 600.0
"""With workers elsewhere, a start-up sweep deletes only temp files this old (younger ones may be in use;
``app.jobs.queue.temp_grace_s``)."""


class CeleryQueue:
    """The server's side of ``GROUNDRISK_QUEUE=celery``: sends "a job is ready" messages, runs nothing (and
    recovers nothing at start: the workers may be running the jobs that are marked running)."""

    def __init__(self, broker_url: str):
        self.app = celery_app(broker_url)

    def start(self) -> None:
        pass

    def wake(self, *job_ids: int) -> None:
        for job_id in job_ids or (None,):
            if not send(self.app, job_id):
                break  # the broker is away: the others stay queued as well, for the sweep

    def stop(self, timeout: float = 30.0) -> None:
        self.app.close()

    def health(self) -> None:
        """None: the workers are other processes (``groundrisk worker``), not watched from here."""
        return None


def celery_app(broker_url: str) -> Celery:
    from celery import Celery

    app = Celery("groundrisk", broker=broker_url, set_as_current=False)
    app.conf.update(task_default_queue=QUEUE, task_ignore_result=True, worker_prefetch_multiplier=1,
                    broker_connection_retry_on_startup=True, worker_hijack_root_logger=True)
    return app


def send(app: Celery, job_id: int | None) -> bool:
    """Send one "a job is ready" message; a broker that cannot be reached is logged (the job stays queued
    and a worker's sweep sends it later), never raised to the request that queued the job."""
    try:
        app.send_task(TASK, args=[job_id], queue=QUEUE, retry=True,
                      retry_policy={"max_retries": 2, "interval_start": 0.2, "interval_step": 0.5})
        return True
    except Exception as exc:  # kombu's OperationalError and the socket errors under it
        log.warning("job %s stays queued: the broker could not be reached (%s)", job_id, exc)
        return False


def sweep(app: Celery, session_factory: sessionmaker[Session], *, only_if_idle: bool) -> int:
    """Send a message for every queued job (with ``only_if_idle``: only while the broker queue is empty, so
    messages that are merely waiting are not doubled); returns how many were sent."""
    if only_if_idle:
        with app.connection_for_read() as conn:
            if conn.default_channel.queue_declare(queue=QUEUE).message_count:
                return 0
    with session_factory() as session:
        ids = jobs.queued_ids(session)
    return sum(send(app, job_id) for job_id in ids)


def _alone(app: Celery) -> bool:
    """Whether no other worker answers a ping (called before this one consumes anything)."""
    return not app.control.ping(timeout=PING_TIMEOUT_S)


def run_worker(settings: Settings) -> None:
    """``groundrisk worker``: a Celery worker with ``settings.worker_concurrency`` threads that runs jobs on the
    server's database and files (GROUNDRISK_DATABASE_URL, GROUNDRISK_DATA_DIR) with the active model version."""
    from celery import signals

    from app.db import make_engine, make_session_factory
    from app.services import audit, model_versions

    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")  # Celery's from its start
    engine = make_engine(settings.database_url)
    session_factory = make_session_factory(engine)
    audit.key_sessions(session_factory, settings.data_dir)
    storage = Storage(settings.files_dir)
    model = ModelHandle.load(settings)
    with session_factory() as session:
        model_versions.sync(session, model, settings.threads)
    log.info("model: %s", model.status)
    app = celery_app(settings.broker_url)
    runtime = Runtime(settings, session_factory, storage, model, orthomosaic_tasks.for_jobs(app, settings.stale_s))
    stopping, done, training = threading.Event(), threading.Event(), threading.Event()
    handoff: list[int | None] = []  # messages for other workers, sent once this one has stopped consuming

    def ran_job(ran: int, lane: str, job_id: int | None) -> None:
        log.info("ran job %d (%s)", ran, f"message for job {job_id}" if lane == "pool" else "training lane")
        with session_factory() as session:
            job = session.get(models.Job, ran)
            if job is not None and job.status == JobStatus.QUEUED:  # a video or retrain stopped by the shutdown
                handoff.append(ran)

    @app.task(name=TASK)
    def job_ready(job_id: int | None) -> None:
        """Run queued media jobs, oldest first, until none is left or the worker is stopping (and tell the
        training lane: the message may be a retrain's)."""
        if stopping.is_set():  # taken while shutting down: pass it on
            handoff.append(job_id)
            return
        training.set()
        with session_factory() as session:
            model_versions.sync(session, model, settings.threads)  # an admin may have activated another version
        while not stopping.is_set() and (ran := run_job(runtime, stopping.is_set, lane_kinds("media"))):
            ran_job(ran, "pool", job_id)

    def training_lane() -> None:
        """Retrain jobs, one at a time, beside the pool (woken by messages, else every ``sweep_s``)."""
        while not stopping.is_set():
            while not stopping.is_set() and (ran := run_job(runtime, stopping.is_set, lane_kinds("training"))):
                ran_job(ran, "training", None)
            training.wait(settings.sweep_s)
            training.clear()

    def sweep_loop() -> None:
        while not done.wait(settings.sweep_s):
            try:
                recover(session_factory, jobs.heartbeat_cutoff(settings.stale_s))  # dead workers' jobs
                if n := sweep(app, session_factory, only_if_idle=True):
                    log.info("sent %d message(s) for queued jobs the broker had lost", n)
            except Exception as exc:  # the broker or the database is away: try again next time
                log.warning("sweep failed: %s", exc)

    def shutting_down(**_) -> None:
        stopping.set()
        training.set()

    orthomosaic_tasks.register(app, settings)  # an orthomosaic's windows, sent by `groundrisk predict`
    signals.worker_shutting_down.connect(shutting_down, weak=False)
    storage.sweep_temp(TEMP_GRACE_S)
    if _alone(app):
        recover(session_factory)
    else:
        log.info("other workers are alive: only jobs without a heartbeat for %g s are re-queued", settings.stale_s)
        recover(session_factory, jobs.heartbeat_cutoff(settings.stale_s))
    sweep(app, session_factory, only_if_idle=False)
    threading.Thread(target=sweep_loop, name="groundrisk-sweep", daemon=True).start()
    lane = threading.Thread(target=training_lane, name="groundrisk-training", daemon=True)
    lane.start()
    try:
        app.worker_main(["worker", "--pool", "threads", "--concurrency", str(settings.worker_concurrency),
                         "--queues", QUEUE, "--hostname", f"groundrisk-{os.getpid()}@%h", "--loglevel", "INFO",
                         "--without-mingle", "--without-gossip"])
    finally:
        done.set()
        stopping.set()
        training.set()
        lane.join(60)  # a running retrain stops at its next progress report and goes back to the queue
        for job_id in handoff:
            send(app, job_id)
        engine.dispose()

