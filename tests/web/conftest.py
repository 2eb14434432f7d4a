"""Web fixtures: a migrated template SQLite file copied per test, the app on it with the tiny model,
a real uvicorn server on loopback, synthetic images."""

from __future__ import annotations

import io
import shutil
import socket
import threading
import time
from pathlib import Path

import httpx
import numpy as np
import pytest
from fastapi.testclient import TestClient
from PIL import Image

from app.config import Settings
from app.db import upgrade
from app.main import create_app

DB_NAME = "groundrisk.sqlite3"


@pytest.fixture(scope="session")
def template_db(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("template") / DB_NAME
    upgrade(f"sqlite:///{path}")
    return path


def make_settings(data_dir: Path, template_db: Path, model: Path | None) -> Settings:
    data_dir.mkdir(parents=True, exist_ok=True)
    shutil.copy(template_db, data_dir / DB_NAME)
    return Settings.from_env(env={}, data_dir=data_dir, model=model, threads=1, max_upload_bytes=8_000_000,
                             max_pixels=40_000_000)


@pytest.fixture
def settings(tmp_path, template_db, tiny_model) -> Settings:
    return make_settings(tmp_path / "data", template_db, tiny_model)


@pytest.fixture
def client(settings):
    with TestClient(create_app(settings)) as c:
        yield c


def synthetic_rgb(width: int = 300, height: int = 200) -> np.ndarray:
    """Smooth structured test image (not noise)."""
    y, x = np.mgrid[0:height, 0:width]
    img = np.stack([(x * 0.8) % 256, (y * 1.2) % 256, ((x + y) * 0.5) % 256], axis=2)
    return img.astype(np.uint8)


def encode(rgb: np.ndarray, fmt: str = "JPEG", **kw) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(rgb).save(buf, format=fmt, **kw)
    return buf.getvalue()


def wait_job(get, job_id: int, timeout: float = 60.0) -> dict:
    """Poll GET /api/jobs/{id} until it is done or failed."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        job = get(f"/api/jobs/{job_id}").json()
        if job["status"] in ("done", "failed"):
            return job
        time.sleep(0.05)
    raise AssertionError(f"job {job_id} did not finish in {timeout} s: {job}")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class LiveServer:
    """uvicorn serving create_app(settings) in a thread on a free loopback port."""

    def __init__(self, settings: Settings):
        import uvicorn

        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        config = uvicorn.Config(create_app(settings), host="127.0.0.1", port=self.port, log_level="warning")
        self.server = uvicorn.Server(config)
        self.thread = threading.Thread(target=self.server.run, daemon=True)

    def __enter__(self) -> LiveServer:
        self.thread.start()
        deadline = time.monotonic() + 30
        while not self.server.started:
            if time.monotonic() > deadline or not self.thread.is_alive():
                raise RuntimeError("uvicorn did not start")
            time.sleep(0.02)
        return self

    def __exit__(self, *exc) -> None:
        self.server.should_exit = True
        self.thread.join(30)


@pytest.fixture
def live_server(settings):
    with LiveServer(settings) as server:
        yield server


@pytest.fixture
def http(live_server):
    with httpx.Client(base_url=live_server.url, timeout=30) as c:
        yield c
