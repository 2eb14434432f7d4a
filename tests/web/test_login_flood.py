"""Issue 35 (1): an anonymous login flood against a real server on a real SQLite file must not hold the database's
write lock through the password hash (other writers and the job workers got "database is locked"), the worker's
lanes survive errors of their loop (a locked database) and a lane whose thread died is started again, which
/healthz reports."""

from __future__ import annotations

import ctypes
import itertools
import sqlite3
import threading
import time
from contextlib import ExitStack

import httpx
import pytest
from sqlalchemy import insert, select

from app import models
from app.db import make_engine, make_session_factory
from app.jobs.worker import Worker
from app.services import accounts
from app.services.job_kinds import Runtime
from app.services.predictions import ModelHandle
from app.storage import Storage
from tests.pg_server import WEB_TESTS_ON_POSTGRES
from tests.web.conftest import DB_NAME, bearer, encode, synthetic_rgb, wait_job

FLOOD_S = 4.0
FLOODERS = 4


def _lock_waits(db_path, until: float) -> list[float]:
    """How long each attempt to take the database's write lock waited (BEGIN IMMEDIATE on a raw connection,
    every 20 ms until ``until``)."""
    conn = sqlite3.connect(db_path, timeout=30, isolation_level=None)
    waits = []
    try:
        while time.monotonic() < until:
            t0 = time.monotonic()
            conn.execute("BEGIN IMMEDIATE")
            waits.append(time.monotonic() - t0)
            conn.execute("ROLLBACK")
            time.sleep(0.02)
    finally:
        conn.close()
    return waits


def test_a_login_flood_holds_no_write_lock_and_spares_writers_and_workers(settings, live_server, capsys):
    names = itertools.count()
    statuses: list[int] = []
    until = time.monotonic() + FLOOD_S

    def flood():
        with httpx.Client(base_url=live_server.url, timeout=60) as c:
            while time.monotonic() < until:
                r = c.post("/login", data={"username": f"nobody{next(names)}", "password": "wrong-password"},
                           follow_redirects=False)
                statuses.append(r.status_code)

    waits: list[float] = []
    flooders = [threading.Thread(target=flood) for _ in range(FLOODERS)]
    prober = threading.Thread(target=lambda: waits.extend(_lock_waits(settings.data_dir / DB_NAME, until)))
    for t in [*flooders, prober]:
        t.start()
    with httpx.Client(base_url=live_server.url, timeout=60, headers=bearer("analyst")) as c:
        writes = [c.post("/api/flights", json={"name": f"during flood {i}"}).status_code for i in range(5)]
        flight = c.post("/api/flights", json={"name": "upload"}).json()["id"]
        r = c.post(f"/api/flights/{flight}/media",
                   files=[("files", ("a.jpg", encode(synthetic_rgb()), "image/jpeg"))])
        for t in [*flooders, prober]:
            t.join()
        assert r.status_code == 200, r.text
        job = wait_job(c.get, r.json()[0]["prediction"]["job"]["id"])
        health = c.get("/healthz")
    with capsys.disabled():
        print(f"\nlogin flood ({FLOODERS} threads, {FLOOD_S:g} s): {len(statuses)} logins {sorted(set(statuses))}, "
              f"write lock waited at most {max(waits) * 1e3:.0f} ms over {len(waits)} tries")
    assert statuses and set(statuses) <= {401, 503}, sorted(set(statuses))
    assert writes == [201] * 5 and job["status"] == "done", job
    assert waits and max(waits) < 1.0, f"the write lock was held up to {max(waits):.2f} s during the flood"
    assert health.status_code == 200 and health.json()["workers"]["ok"]
    assert [lane["alive"] for lane in health.json()["workers"]["lanes"]] == [True] * 3


def _worker(settings, poll_s: float) -> Worker:
    engine = make_engine(settings.database_url)
    runtime = Runtime(settings, make_session_factory(engine), Storage(settings.files_dir), ModelHandle.load(settings))
    return Worker(runtime, poll_s=poll_s, lanes=(("all", None),))


def _job(worker: Worker, kind: str = "no-such-kind") -> int:
    with worker.runtime.session_factory() as session:
        job_id = session.execute(insert(models.Job).values(kind=kind, status="queued")
                                 .returning(models.Job.id)).scalar_one()
        session.commit()
    return job_id


def _status(worker: Worker, job_id: int, timeout: float = 20.0) -> models.Job:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        with worker.runtime.session_factory() as session:
            job = session.scalar(select(models.Job).where(models.Job.id == job_id))
        if job.status != "queued":
            return job
        time.sleep(0.05)
    return job


@pytest.mark.skipif(WEB_TESTS_ON_POSTGRES, reason="holds SQLite's file lock; PostgreSQL locks rows, not the file")
def test_a_lane_survives_a_locked_database(settings):
    worker = _worker(settings, poll_s=3.0)
    worker.start()
    locker = sqlite3.connect(settings.data_dir / DB_NAME, isolation_level=None)
    try:
        time.sleep(0.5)  # the lane found nothing queued and waits out its poll
        job_id = _job(worker)
        locker.execute("BEGIN IMMEDIATE")  # the lane's claim waits out the busy timeout (5 s), then fails
        deadline = time.monotonic() + 15
        while not worker.health()["lanes"][0]["errors"] and time.monotonic() < deadline:
            time.sleep(0.1)
        locker.execute("ROLLBACK")
        job = _status(worker, job_id)
        lane = worker.health()["lanes"][0]
        assert lane["errors"] >= 1 and "locked" in lane["last_error"] and lane["alive"]
        assert job.status == "failed" and "no runner" in job.error  # taken and run once the lock went
    finally:
        locker.close()
        worker.stop()
        worker.runtime.session_factory.kw["bind"].dispose()  # the lane's pooled connections


@pytest.mark.filterwarnings("ignore::pytest.PytestUnhandledThreadExceptionWarning")  # the lane killed on purpose
@pytest.mark.skipif(WEB_TESTS_ON_POSTGRES, reason="a thread killed mid-claim leaves its PostgreSQL connection for the "
                    "garbage collector to warn about in a later test; the restart does not depend on the database")
def test_a_dead_lane_is_started_again_and_healthz_says_so(settings, app_client):
    worker = app_client.app.state.groundrisk.worker
    lane = worker._lanes[0]
    dead = lane.thread
    ctypes.pythonapi.PyThreadState_SetAsyncExc(ctypes.c_ulong(dead.ident), ctypes.py_object(SystemExit))
    lane.wake.set()  # the exception lands when the thread next runs Python code
    dead.join(10)
    assert not dead.is_alive()
    health = app_client.get("/healthz").json()["workers"]
    assert health["ok"] and health["lanes"][0] == {**health["lanes"][0], "alive": True, "restarts": 1}
    assert lane.thread is not dead and lane.thread.is_alive()


def test_logins_wait_for_a_hashing_slot_and_are_refused_when_none_frees(app_client, monkeypatch):
    monkeypatch.setattr(accounts.HASHING, "wait_s", 0.3)
    with ExitStack() as taken:
        for _ in range(accounts.HASH_CONCURRENCY):  # every slot held, as by a flood of logins in flight
            taken.enter_context(accounts.HASHING.slot())
        r = app_client.post("/login", data={"username": "analyst", "password": "x" * 12}, follow_redirects=False)
        assert r.status_code == 503 and "busy checking passwords" in r.text and r.headers["retry-after"] == "5"
    r = app_client.post("/login", data={"username": "analyst", "password": "x" * 12}, follow_redirects=False)
    assert r.status_code == 401
