"""PostgreSQL as the database, on a real server (``tests.pg_server``): the same Alembic migrations go up to
every head and back to base and match the ORM tables, the audit trail and risk-table versions are guarded by
triggers, concurrent workers never claim the same job and the sweep recovers only jobs whose heartbeat is
stale (both checked on SQLite too), and an upload goes through prediction via the app; the CLI migrates and
creates users there, and ``backup`` points to pg_dump.

Skipped without PostgreSQL's server binaries on a developer machine; in CI (``CI`` set) they are required.
"""

from __future__ import annotations

import io
import itertools
import threading
from datetime import timedelta

import pytest
from alembic import command
from alembic.autogenerate import compare_metadata
from alembic.config import Config
from alembic.migration import MigrationContext
from fastapi.testclient import TestClient
from sqlalchemy import Engine, inspect, select, text
from sqlalchemy.engine import make_url
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session, sessionmaker

from app import models
from app.cli import main
from app.config import Settings
from app.db import MIGRATIONS_DIR, Base, make_engine, make_session_factory, upgrade
from app.jobs.worker import recover
from app.main import create_app
from app.services import accounts, jobs
from tests.web.conftest import encode, synthetic_rgb, wait_job

NAMES = itertools.count()
TRIGGER_FUNCTIONS = {"audit_events_append_only", "risk_table_immutable"}


@pytest.fixture
def pg_url(postgres) -> str:
    """A new, empty database on the session's server."""
    return postgres.create(f"pg_{next(NAMES)}")


@pytest.fixture
def engine(pg_url):
    upgrade(pg_url)
    engine = make_engine(pg_url)
    yield engine
    engine.dispose()


def _functions(conn) -> set[str]:
    return set(conn.scalars(text("SELECT proname FROM pg_proc JOIN pg_namespace n ON n.oid = pronamespace "
                                 "WHERE nspname = 'public'")))


def test_migrations_up_down_and_match_the_models(pg_url):
    upgrade(pg_url)
    upgrade(pg_url)  # already at every head: a no-op
    engine = make_engine(pg_url)
    try:
        with engine.connect() as conn:
            assert compare_metadata(MigrationContext.configure(conn), Base.metadata) == []
            assert _functions(conn) == TRIGGER_FUNCTIONS
        cfg = Config()
        cfg.set_main_option("script_location", str(MIGRATIONS_DIR))
        cfg.attributes["engine"] = engine
        command.downgrade(cfg, "base")
        assert set(inspect(engine).get_table_names()) == {"alembic_version"}
        with engine.connect() as conn:
            assert _functions(conn) == set()
    finally:
        engine.dispose()
    upgrade(pg_url)  # and up again from base


def test_audit_trail_is_append_only_and_table_versions_immutable(engine):
    with make_session_factory(engine)() as session:
        accounts.create_user(session, username="ann", role="admin", password="long-enough-1", actor="tests")
    for sql in ("UPDATE audit_events SET actor = 'x'", "DELETE FROM audit_events", "TRUNCATE audit_events"):
        with engine.connect() as conn, pytest.raises(IntegrityError, match="append-only"):
            conn.execute(text(sql))
    with engine.begin() as conn:
        conn.execute(text("INSERT INTO risk_table (name, version, note, levels, author, created_at, is_default) "
                          "VALUES ('t', 1, '', '[]', 'tests', now(), false)"))
        conn.execute(text("UPDATE risk_table SET is_default = true"))  # the one column that may change
    with engine.connect() as conn, pytest.raises(IntegrityError, match="immutable"):
        conn.execute(text("UPDATE risk_table SET levels = '[1]'"))
    with engine.connect() as conn:
        assert conn.scalar(text("SELECT count(*) FROM audit_events")) == 1


def _queue(url: str, n: int) -> tuple[Engine, sessionmaker[Session]]:
    """A migrated database at ``url`` with ``n`` queued jobs; its engine and session factory."""
    upgrade(url)
    engine = make_engine(url)
    factory = make_session_factory(engine)
    with factory() as session:
        flight = models.Flight(name="queue")
        media = models.Media(flight=flight, filename="a.png", mime="image/png", width=1, height=1, size_bytes=1,
                             sha256="0" * 64)
        for _ in range(n):
            prediction = models.Prediction(media=media)
            session.add(models.Job(media=media, prediction=prediction))
        session.commit()
    return engine, factory


BACKENDS = [pytest.param("postgresql", marks=pytest.mark.postgres), "sqlite"]
"""The ``backend`` of a test run on both databases (with :func:`_url`); the PostgreSQL one is marked ``postgres``."""


def _url(backend: str, request, tmp_path) -> str:
    return request.getfixturevalue("pg_url") if backend == "postgresql" else f"sqlite:///{tmp_path / 'q.sqlite3'}"


@pytest.mark.parametrize("backend", BACKENDS)
def test_concurrent_workers_never_claim_the_same_job(backend, request, tmp_path):
    url = _url(backend, request, tmp_path)
    engine, factory = _queue(url, 40)
    claimed: list[list[int]] = [[] for _ in range(4)]
    start = threading.Barrier(len(claimed))

    def work(mine: list[int]) -> None:
        with factory() as session:
            start.wait()
            while (job := jobs.claim_next(session)) is not None:
                mine.append(job.id)

    threads = [threading.Thread(target=work, args=(mine,)) for mine in claimed]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    everything = [i for mine in claimed for i in mine]
    assert sorted(everything) == sorted(set(everything)) and len(everything) == 40
    with factory() as session:
        assert set(session.scalars(select(models.Job.status))) == {"running"}
        assert set(session.scalars(select(models.Prediction.status))) == {"running"}
    engine.dispose()


@pytest.mark.parametrize("backend", BACKENDS)
def test_the_sweep_recovers_only_jobs_whose_heartbeat_is_stale(backend, request, tmp_path):
    """A claim sets the heartbeat and progress refreshes it; with other workers alive (``stale_before``) only
    the running or cancelling jobs of dead workers are recovered, at a lone worker's start all of them."""
    engine, factory = _queue(_url(backend, request, tmp_path), 5)
    long_ago = models.utcnow() - timedelta(hours=1)
    with factory() as session:
        dead, live, slow, dead_cancel, live_cancel = claimed = [jobs.claim_next(session) for _ in range(5)]
        assert all(j.heartbeat_at is not None and j.heartbeat_at == j.started_at for j in claimed)
        for job in claimed:
            job.heartbeat_at = long_ago
        live.heartbeat_at = live_cancel.heartbeat_at = models.utcnow()
        for job in (dead_cancel, live_cancel):
            job.status = job.prediction.status = "cancelling"
        session.commit()
        jobs.progress(session, slow, 0.5, "frame 1/2")  # a live worker's next frame
        assert slow.heartbeat_at > long_ago + timedelta(minutes=59)
        ids = {j.id: name for j, name in zip(claimed, ["dead", "live", "slow", "dead_cancel", "live_cancel"],
                                              strict=True)}
        dead_id = dead.id

    def states() -> dict[str, tuple[str, str]]:
        with factory() as session:
            return {ids[j.id]: (j.status, j.prediction.status) for j in session.scalars(select(models.Job))}

    recover(factory, jobs.heartbeat_cutoff(300))  # the periodic sweep while other workers are alive
    assert states() == {"dead": ("queued", "queued"), "live": ("running", "running"), "slow": ("running", "running"),
                        "dead_cancel": ("cancelled", "cancelled"), "live_cancel": ("cancelling", "cancelling")}
    recover(factory, jobs.heartbeat_cutoff(300))  # nothing more is stale
    assert states()["live"] == ("running", "running")
    with factory() as session:
        assert jobs.claim_next(session).id == dead_id  # back in the queue, claimed afresh
    recover(factory)  # a lone worker's start: every running job and pending cancel
    assert states() == {"dead": ("queued", "queued"), "live": ("queued", "queued"), "slow": ("queued", "queued"),
                        "dead_cancel": ("cancelled", "cancelled"), "live_cancel": ("cancelled", "cancelled")}
    engine.dispose()


def test_upload_to_prediction_through_the_app(pg_url, tmp_path, tiny_model):
    upgrade(pg_url)
    engine = make_engine(pg_url)
    with make_session_factory(engine)() as session:
        user = accounts.create_user(session, username="pat", role="analyst", password="long-enough-1", actor="tests")
        token = accounts.create_token(session, user=user, name="tests", actor="tests")
    engine.dispose()
    settings = Settings.from_env(env={}, data_dir=tmp_path / "data", database_url=pg_url, model=tiny_model, threads=1)
    with TestClient(create_app(settings), headers={"Authorization": f"Bearer {token}"}) as c:
        flight = c.post("/api/flights", json={"name": "on postgres", "altitude_m": 30}).json()["id"]
        r = c.post(f"/api/flights/{flight}/media", files=[("files", ("a.jpg", encode(synthetic_rgb()), "image/jpeg"))])
        (item,) = r.json()
        assert wait_job(c.get, item["prediction"]["job"]["id"])["status"] == "done"
        media = c.get(f"/api/media/{item['id']}").json()
        assert media["prediction"]["status"] == "done" and abs(sum(media["prediction"]["class_shares"]) - 1) < 1e-6
        layer = c.get(f"/api/media/{item['id']}/layers/risk.png")
        assert layer.status_code == 200 and layer.content.startswith(b"\x89PNG")
        assert [m["id"] for m in c.get(f"/api/flights/{flight}/media").json()] == [item["id"]]
        assert c.get("/api/media/3000000000").status_code == 422  # beyond INTEGER: refused, not a server error
        assert c.post("/api/flights", json={"name": "nul\x00"}).status_code == 422  # text cannot hold NUL


def test_cli_on_postgres(pg_url, tmp_path, monkeypatch, capsys):
    missing = make_url(pg_url).set(drivername="postgresql", database="no_such_db")  # plain scheme: psycopg too
    monkeypatch.setenv("GROUNDRISK_DATABASE_URL", missing.render_as_string(hide_password=False))
    assert main(["db", "upgrade", "--data-dir", str(tmp_path)]) == 1
    err = capsys.readouterr().err
    assert err.startswith("groundrisk: error: database:") and "no_such_db" in err and "Traceback" not in err
    monkeypatch.setenv("GROUNDRISK_DATABASE_URL", pg_url.replace("postgresql+psycopg://", "postgresql://"))
    assert main(["db", "upgrade", "--data-dir", str(tmp_path)]) == 0
    monkeypatch.setattr("sys.stdin", io.StringIO("a-long-password\n"))
    assert main(["user", "create", "root", "--role", "admin", "--data-dir", str(tmp_path)]) == 0
    assert main(["backup", "--out", str(tmp_path / "b.tar.gz"), "--data-dir", str(tmp_path)]) == 2
    assert "pg_dump" in capsys.readouterr().err and not (tmp_path / "b.tar.gz").exists()


def test_media_sizes_beyond_32_bits_fit(engine):
    # PostgreSQL's INTEGER stops at 2 GiB; migration 0006 makes media.size_bytes a BIGINT
    with make_session_factory(engine)() as session:
        flight = models.Flight(name="long flight")
        session.add(flight)
        session.flush()
        session.add(models.Media(flight_id=flight.id, kind="video", filename="long.mp4", mime="video/mp4",
                                 sha256="0" * 64, size_bytes=5 * 2**30, width=1920, height=1080))
        session.commit()
        assert session.scalars(select(models.Media.size_bytes)).one() == 5 * 2**30
