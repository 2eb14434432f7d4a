"""GROUNDRISK_QUEUE=celery with real processes: a redis-server on a free loopback port, ``groundrisk worker``
and the server both started through docker/entrypoint.sh (migrate, then serve or work) on one data dir and
database. Image jobs run on the worker; a video is cancelled there, and one stopped by the worker's shutdown
resumes on the next worker; jobs created with no worker, or whose message never reached the broker, or left
running by a worker that died, run once a worker starts, and one left by a dead worker while another is running
runs after the live one's sweep. A retrain job runs in a worker's training lane. The embedded server never
imports Celery, and docker/compose.yaml wires app, worker, PostgreSQL and Redis around one data volume."""

from __future__ import annotations

import itertools
import os
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import replace
from datetime import timedelta
from pathlib import Path

import httpx
import pytest
import redis
import yaml
from sqlalchemy import text

from app.config import Settings, SettingsError
from app.jobs.celery_tasks import QUEUE
from app.models import utcnow
from tests.web.conftest import accepted_labels, bearer, connect, encode, free_port, synthetic_rgb, wait_job
from tests.web.test_video_api import make_video

pytestmark = pytest.mark.celery

ROOT = Path(__file__).resolve().parents[2]
ENTRYPOINT = ROOT / "docker" / "entrypoint.sh"
REDIS = shutil.which("redis-server")
databases = itertools.count(1)  # each test its own Redis database number


@pytest.fixture(scope="module")
def redis_url():
    if REDIS is None:
        if os.environ.get("CI"):
            pytest.fail("redis-server is required in CI (.ci/run installs it)")
        pytest.skip("redis-server is not installed")
    port = free_port()
    proc = subprocess.Popen([REDIS, "--port", str(port), "--bind", "127.0.0.1", "--save", "", "--appendonly", "no",
                             "--daemonize", "no"], stdout=subprocess.DEVNULL)
    url = f"redis://127.0.0.1:{port}"
    deadline = time.monotonic() + 20
    while True:
        try:
            redis.Redis.from_url(url).ping()
            break
        except redis.ConnectionError:
            assert time.monotonic() < deadline and proc.poll() is None, "redis-server did not start"
            time.sleep(0.05)
    yield url
    proc.terminate()
    proc.wait(10)


class Stack:
    """The server and workers of one installation, each a process started through the image's entrypoint."""

    def __init__(self, settings, broker_url: str, logs: Path):
        self.settings, self.broker_url, self.logs = settings, broker_url, logs
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.procs: list[subprocess.Popen] = []
        self.workers = itertools.count(1)
        self.extra_env: dict[str, str] = {}  # more GROUNDRISK_* settings for the processes started next

    def env(self, broker_url: str) -> dict[str, str]:
        env = {k: v for k, v in os.environ.items() if not k.startswith("GROUNDRISK_")}
        return env | {"PATH": f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}",
                      "GROUNDRISK_DATA_DIR": str(self.settings.data_dir),
                      "GROUNDRISK_DATABASE_URL": self.settings.database_url,
                      "GROUNDRISK_MODEL": str(self.settings.model), "GROUNDRISK_THREADS": "1",
                      "GROUNDRISK_QUEUE": "celery", "GROUNDRISK_BROKER_URL": broker_url,
                      "GROUNDRISK_HOST": "127.0.0.1", "GROUNDRISK_PORT": str(self.port)} | self.extra_env

    def _start(self, args: list[str], log: Path, broker_url: str) -> subprocess.Popen:
        with log.open("ab") as out:  # the child keeps its own copy of the descriptor
            proc = subprocess.Popen(["sh", str(ENTRYPOINT), *args], cwd=ROOT, env=self.env(broker_url),
                                    stdout=out, stderr=subprocess.STDOUT)
        self.procs.append(proc)
        return proc

    def serve(self, broker_url: str | None = None) -> None:
        """The server (its messages go to ``broker_url``, default the workers' broker)."""
        log = self.logs / "server.log"
        proc = self._start([], log, broker_url or self.broker_url)
        deadline = time.monotonic() + 90
        while True:
            try:
                if httpx.get(f"{self.url}/healthz", timeout=2).status_code == 200:
                    return
            except httpx.TransportError:
                pass
            assert time.monotonic() < deadline and proc.poll() is None, log.read_text()[-3000:]
            time.sleep(0.1)

    def worker(self) -> tuple[subprocess.Popen, Path]:
        """A ``groundrisk worker``, once Celery says it is ready; returns the process and its log."""
        log = self.logs / f"worker-{next(self.workers)}.log"
        proc = self._start(["worker"], log, self.broker_url)
        deadline = time.monotonic() + 90
        while " ready." not in log.read_text():
            assert time.monotonic() < deadline and proc.poll() is None, log.read_text()[-3000:]
            time.sleep(0.1)
        return proc, log

    def client(self) -> httpx.Client:
        return httpx.Client(base_url=self.url, headers=bearer("analyst"), timeout=30)

    def close(self) -> None:
        for proc in self.procs:
            if proc.poll() is None:
                proc.terminate()
        for proc in self.procs:
            try:
                proc.wait(60)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(10)


@pytest.fixture
def stack(settings, redis_url, tmp_path):
    s = Stack(settings, f"{redis_url}/{next(databases) % 16}", tmp_path)
    yield s
    s.close()


def upload(c: httpx.Client, *files: tuple[str, bytes, str], options: str | None = None) -> list[dict]:
    flight = c.post("/api/flights", json={"name": "celery"}).json()["id"]
    r = c.post(f"/api/flights/{flight}/media", files=[("files", f) for f in files],
               data={"video": options} if options else None)
    assert r.status_code == 200, r.text
    return r.json()


def image(name: str = "a.jpg", width: int = 300) -> tuple[str, bytes, str]:
    return name, encode(synthetic_rgb(width, 200)), "image/jpeg"


def wait_status(c: httpx.Client, job_id: int, wanted: str, timeout: float = 60.0) -> dict:
    deadline = time.monotonic() + timeout
    while (job := c.get(f"/api/jobs/{job_id}").json())["status"] != wanted:
        assert time.monotonic() < deadline, job
        time.sleep(0.05)
    return job


def test_image_job_runs_on_the_worker(stack):
    _, log = stack.worker()
    stack.serve()
    with stack.client() as c:
        (item,) = upload(c, image())
        job_id = item["prediction"]["job"]["id"]
        job = wait_job(c.get, job_id)
        assert job["status"] == "done" and job["attempts"] == 1, job
        media = c.get(f"/api/media/{item['id']}").json()
        assert media["prediction"]["status"] == "done" and media["prediction"]["model_name"] == "tiny-test"
        r = c.get(f"/api/media/{item['id']}/layers/risk.png")
        assert r.status_code == 200 and r.headers["content-type"] == "image/png"
    assert f"ran job {job_id} (message for job {job_id})" in log.read_text()
    assert "ran job" not in (stack.logs / "server.log").read_text()


def test_job_queued_with_no_worker_runs_once_one_starts(stack):
    stack.serve()
    with stack.client() as c:
        (item,) = upload(c, image())
        job_id = item["prediction"]["job"]["id"]
        time.sleep(1.5)
        assert c.get(f"/api/jobs/{job_id}").json()["status"] == "queued"  # the server runs no job itself
        stack.worker()
        assert wait_job(c.get, job_id)["status"] == "done"


def test_lost_messages_and_a_dead_workers_job_run_when_a_worker_starts(stack):
    stack.serve(broker_url=f"redis://127.0.0.1:{free_port()}/0")  # nothing listens there: no message arrives
    with stack.client() as c:
        first, second = upload(c, image("a.jpg"), image("b.jpg", 320))  # accepted and queued all the same
        ids = [first["prediction"]["job"]["id"], second["prediction"]["job"]["id"]]
        with connect(stack.settings) as conn:  # the second as a worker killed mid-job leaves it
            conn.execute(text("update job set status = 'running', attempts = 1 where id = :id"), {"id": ids[1]})
            conn.execute(text("update prediction set status = 'running' where id = :id"),
                         {"id": second["prediction"]["id"]})
            conn.commit()
        _, log = stack.worker()
        jobs = [wait_job(c.get, job_id) for job_id in ids]
    assert [j["status"] for j in jobs] == ["done", "done"] and [j["attempts"] for j in jobs] == [1, 2], jobs
    assert "could not be reached" in (stack.logs / "server.log").read_text()
    assert "re-queued 1 interrupted job(s)" in log.read_text()


def test_a_dead_workers_job_is_run_by_a_live_worker_after_its_sweep(stack):
    """With a worker already running (it re-queued what there was at its start), a job left running by a worker
    that died is re-queued by the live worker's sweep once its heartbeat is older than GROUNDRISK_STALE_S."""
    stack.extra_env = {"GROUNDRISK_SWEEP_S": "0.5", "GROUNDRISK_STALE_S": "3"}
    proc, log = stack.worker()
    stack.serve(broker_url=f"redis://127.0.0.1:{free_port()}/0")  # no message from the server: only the sweep's
    proc.send_signal(signal.SIGSTOP)  # so that its sweep cannot send a message for the job before it is marked
    try:
        with stack.client() as c:
            (item,) = upload(c, image())
            job_id = item["prediction"]["job"]["id"]
            with connect(stack.settings) as conn:  # as a worker killed mid-job leaves it, its last heartbeat old
                conn.execute(text("update job set status = 'running', attempts = 1, started_at = :t, "
                                  "heartbeat_at = :t where id = :id"),
                             {"id": job_id, "t": utcnow() - timedelta(hours=1)})
                conn.execute(text("update prediction set status = 'running' where id = :id"),
                             {"id": item["prediction"]["id"]})
                conn.commit()
    finally:
        proc.send_signal(signal.SIGCONT)
    with stack.client() as c:
        job = wait_job(c.get, job_id)
        assert c.get(f"/api/media/{item['id']}").json()["prediction"]["status"] == "done"
    assert job["status"] == "done" and job["attempts"] == 2, job
    worker_log = log.read_text()
    assert worker_log.count("re-queued 1 interrupted job(s)") == 1, worker_log  # by the sweep, not at the start
    assert "sent 1 message(s)" in worker_log and f"ran job {job_id} (message for job {job_id})" in worker_log


def test_retrain_job_runs_in_the_workers_training_lane(stack, lite0_model, tmp_path):
    """POST /api/models/retrain on a celery server: the job runs on the worker (its training lane, beside the
    pool), not in the server, and registers a model version."""
    stack.settings = replace(stack.settings, model=lite0_model)
    stack.extra_env = {"GROUNDRISK_TRAINING_DATA": str(tmp_path / "no-base-set")}  # tiny: accepted labels only
    _, log = stack.worker()
    stack.serve()
    with stack.client() as c:
        accepted_labels(c)
        r = c.post("/api/models/retrain", json={"epochs": 1}, headers=bearer("admin"))
        assert r.status_code == 202, r.text
        job_id = r.json()["job"]["id"]
        job = wait_job(c.get, job_id, timeout=180)
        assert job["status"] == "done", job
        assert c.get("/api/models/retrain").json()["model_version"] == job["result"]["model_version"]
        assert any(v["id"] == job["result"]["model_version"] for v in c.get("/api/models").json())
    assert f"ran job {job_id} (training lane)" in log.read_text()
    assert "ran job" not in (stack.logs / "server.log").read_text()


def test_the_periodic_sweep_resends_only_what_the_broker_lost(settings, redis_url):
    """In-process: the server's side sends one message per new job; the sweep adds none while they wait."""
    from fastapi.testclient import TestClient

    from app.jobs.celery_tasks import sweep
    from app.main import create_app

    broker_url = f"{redis_url}/{next(databases) % 16}"
    broker = redis.Redis.from_url(broker_url)
    with TestClient(create_app(replace(settings, queue="celery", broker_url=broker_url))) as c:
        c.headers.update(bearer("analyst"))
        items = upload(c, image("a.jpg"), image("b.jpg", 320))
        assert broker.llen(QUEUE) == 2 and all(i["prediction"]["status"] == "queued" for i in items)
        state = c.app.state.groundrisk
        assert sweep(state.worker.app, state.session_factory, only_if_idle=True) == 0
        broker.flushdb()  # the broker restarted without its data
        assert sweep(state.worker.app, state.session_factory, only_if_idle=True) == 2
        assert broker.llen(QUEUE) == 2


@pytest.fixture(scope="module")
def long_clip(tmp_path_factory) -> bytes:
    return make_video(tmp_path_factory.mktemp("clip") / "long.mp4", frames=240).read_bytes()


def video_under_way(c: httpx.Client, clip: bytes) -> tuple[dict, int]:
    """Upload ``clip`` for every-frame analysis and wait for its first stored frame; (media, job id)."""
    (item,) = upload(c, ("long.mp4", clip, "video/mp4"), options='{"rate_fps": null}')
    deadline = time.monotonic() + 60
    while not c.get(f"/api/media/{item['id']}/frames").json():
        assert time.monotonic() < deadline
        time.sleep(0.05)
    return item, item["prediction"]["job"]["id"]


def test_video_is_cancelled_on_the_worker(stack, long_clip):
    stack.worker()
    stack.serve()
    with stack.client() as c:
        item, job_id = video_under_way(c, long_clip)
        r = c.post(f"/api/jobs/{job_id}/cancel")
        assert r.status_code == 200 and r.json()["status"] == "cancelling", r.text
        job = wait_status(c, job_id, "cancelled")
        frames = c.get(f"/api/media/{item['id']}/frames").json()
    assert job["stage"].startswith("cancelled at frame")
    assert 0 < len(frames) < 240 and [f["position"] for f in frames] == list(range(len(frames)))


def test_video_stopped_by_a_worker_shutdown_resumes_on_the_next(stack, long_clip):
    proc, _ = stack.worker()
    stack.serve()
    with stack.client() as c:
        item, job_id = video_under_way(c, long_clip)
        proc.send_signal(signal.SIGTERM)  # warm shutdown: the video stops before its next frame
        proc.wait(60)
        job = c.get(f"/api/jobs/{job_id}").json()
        assert job["status"] == "queued" and job["stage"].startswith("interrupted at frame"), job
        assert redis.Redis.from_url(stack.broker_url).llen(QUEUE) == 1  # its message, handed on for the next
        stack.worker()
        job = wait_job(c.get, job_id, timeout=120)
        summary = c.get(f"/api/media/{item['id']}/timeline.json").json()["summary"]
    assert job["status"] == "done" and job["attempts"] == 2, job
    assert summary["resumed_from"] > 0 and summary["done"] == 240


def test_the_embedded_server_never_imports_celery(settings):
    code = ("import sys\n"
            "from fastapi.testclient import TestClient\n"
            "from app.config import Settings\n"
            "from app.main import create_app\n"
            "settings = Settings.from_env(env={}, data_dir=sys.argv[1], database_url=sys.argv[2], model=sys.argv[3])\n"
            "with TestClient(create_app(settings)) as c:\n"
            "    assert c.get('/healthz').status_code == 200\n"
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('celery', 'kombu', 'redis')))\n")
    out = subprocess.run([sys.executable, "-c", code, str(settings.data_dir), settings.database_url,
                          str(settings.model)], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == "[]"


def test_compose_file_runs_app_worker_postgres_and_redis_on_one_volume():
    compose = yaml.safe_load((ROOT / "docker" / "compose.yaml").read_text())
    services = compose["services"]
    assert set(services) == {"app", "worker", "postgres", "redis"}
    app, worker = services["app"], services["worker"]
    for s in (app, worker):
        assert s["build"]["dockerfile"] == "docker/Dockerfile" and s["volumes"] == ["groundrisk-data:/data"]
        assert s["environment"]["GROUNDRISK_QUEUE"] == "celery"
        assert s["environment"]["GROUNDRISK_BROKER_URL"] == "redis://redis:6379/0"
        assert s["environment"]["GROUNDRISK_DATABASE_URL"].startswith("postgresql+psycopg://")
    assert worker["command"][0] == "worker" and worker["depends_on"]["app"]["condition"] == "service_healthy"
    postgres = services["postgres"]
    assert postgres["image"] == "postgres:15" and "pg_isready" in postgres["healthcheck"]["test"][1]
    assert services["redis"]["image"].startswith("redis:7")
    assert {"groundrisk-data", "postgres-data"} <= set(compose["volumes"])
    script = ENTRYPOINT.read_text()
    assert script.index("groundrisk db upgrade") < script.index("exec groundrisk worker") < script.index(
        "exec groundrisk serve")


def test_queue_setting_is_checked():
    assert Settings.from_env(env={}).queue == "embedded"
    assert Settings.from_env(env={"GROUNDRISK_QUEUE": "celery", "GROUNDRISK_WORKER_CONCURRENCY": "3"}) \
        .worker_concurrency == 3
    with pytest.raises(SettingsError, match="GROUNDRISK_QUEUE='rabbit': must be one of embedded, celery"):
        Settings.from_env(env={"GROUNDRISK_QUEUE": "rabbit"})
    assert (Settings.from_env(env={}).sweep_s, Settings.from_env(env={}).stale_s) == (60.0, 300.0)
    assert Settings.from_env(env={"GROUNDRISK_STALE_S": "2.5"}).stale_s == 2.5
    with pytest.raises(SettingsError, match="GROUNDRISK_SWEEP_S='0': must be positive"):
        Settings.from_env(env={"GROUNDRISK_SWEEP_S": "0"})
