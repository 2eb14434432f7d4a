"""Web fixtures: a migrated template database copied per test (with one user and API token per role),
the app on it with the tiny model, clients logged in as a role, a real uvicorn server on loopback,
synthetic images.

The template is a SQLite file copied into each test's data dir; with ``GROUNDRISK_TEST_DATABASE=postgresql``
it is a PostgreSQL database (on the session's server, ``tests.pg_server``) and each test gets
``CREATE DATABASE ... TEMPLATE`` of it."""

from __future__ import annotations

import io
import itertools
import re
import shutil
import socket
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import httpx
import numpy as np
import pytest
from fastapi.testclient import TestClient
from PIL import Image
from sqlalchemy import Connection
from sqlalchemy.engine import make_url

from app.config import Settings
from app.db import make_engine, make_session_factory, upgrade
from app.main import create_app, proxy_options
from app.services import audit
from tests.pg_server import WEB_TESTS_ON_POSTGRES, Databases

DB_NAME = "groundrisk.sqlite3"


ROLES = ("admin", "analyst", "annotator", "regulator")
PASSWORDS = {role: f"{role}-password-1" for role in ROLES}
"""Each template database has user ROLE (password PASSWORDS[ROLE]) with role ROLE and token TOKENS[ROLE]."""
TOKENS: dict[str, str] = {}


class TemplateDB:
    """The migrated template database; :meth:`copy` gives one test its own copy."""

    def __init__(self, url: str, postgres: Databases | None = None):
        self.url, self.postgres = url, postgres
        self.copies = itertools.count()

    def copy(self, data_dir: Path) -> str | None:
        """A copy for ``data_dir``'s installation; returns its URL (None: the default SQLite file there)."""
        if self.postgres is None:
            template = Path(make_url(self.url).database)
            shutil.copy(template, data_dir / DB_NAME)
            key = template.parent / "signing" / audit.KEY_FILE  # the template's audit chain key (beside its file)
            (data_dir / "signing").mkdir(mode=0o700, exist_ok=True)
            shutil.copy(key, data_dir / "signing" / audit.KEY_FILE)
            return None
        return self.postgres.create(f"test_{next(self.copies)}", template=make_url(self.url).database)


@pytest.fixture(scope="session")
def template_db(request, tmp_path_factory) -> TemplateDB:
    from app.services import accounts

    if WEB_TESTS_ON_POSTGRES:
        postgres = request.getfixturevalue("postgres")
        template = TemplateDB(postgres.create("template"), postgres)
    else:
        template = TemplateDB(f"sqlite:///{tmp_path_factory.mktemp('template') / DB_NAME}")
    upgrade(template.url)
    engine = make_engine(template.url)
    with make_session_factory(engine)() as session:
        for role in ROLES:
            user = accounts.create_user(session, username=role, role=role, password=PASSWORDS[role], actor="tests")
            TOKENS[role] = accounts.create_token(session, user=user, name="tests", actor="tests")
    engine.dispose()
    return template


def bearer(role: str) -> dict[str, str]:
    """Headers of an API call as ``role`` (a bearer token: no CSRF token needed)."""
    return {"Authorization": f"Bearer {TOKENS[role]}"}


def login(client, role: str = "analyst"):
    """Log ``client`` (TestClient or httpx.Client) in through POST /login; sets its CSRF header."""
    r = client.post("/login", data={"username": role, "password": PASSWORDS[role], "next": "/"},
                    follow_redirects=False)
    assert r.status_code == 303, r.text
    page = client.get("/", headers={"accept": "text/html"}).text
    client.headers["X-CSRF-Token"] = re.search(r'name="csrf-token" content="([^"]*)"', page).group(1)
    return client


@contextmanager
def connect(settings: Settings) -> Iterator[Connection]:
    """A connection to the database of ``settings`` (either backend) past the app, e.g. to try its triggers."""
    engine = make_engine(settings.database_url)
    try:
        with engine.connect() as conn:
            yield conn
    finally:
        engine.dispose()


def make_settings(data_dir: Path, template_db: TemplateDB, model: Path | None) -> Settings:
    data_dir.mkdir(parents=True, exist_ok=True)
    return Settings.from_env(env={}, data_dir=data_dir, database_url=template_db.copy(data_dir), model=model,
                             threads=1, max_upload_bytes=8_000_000, max_pixels=40_000_000)


@pytest.fixture
def settings(tmp_path, template_db, tiny_model, monkeypatch) -> Settings:
    settings = make_settings(tmp_path / "data", template_db, tiny_model)
    if WEB_TESTS_ON_POSTGRES:  # the CLI and servers started by a test find the same installation
        monkeypatch.setenv("GROUNDRISK_DATABASE_URL", settings.database_url)
    return settings


@pytest.fixture
def app_client(settings):
    """A TestClient on the app, not logged in."""
    with TestClient(create_app(settings)) as c:
        yield c


@pytest.fixture
def client(app_client):
    """The app as an analyst (cookie session + CSRF header, like the browser)."""
    return login(app_client, "analyst")


def grass_prediction(settings: Settings, pred_id: int, probs: np.ndarray | None, shape: tuple[int, int],
                     grass: int = 3) -> None:
    """Replace a finished prediction's stored maps (a real write to its database and files): class ``grass``
    everywhere by argmax at ``shape`` (H, W), and the (C, h, w) probabilities ``probs`` (None: none stored)."""
    from sqlalchemy import update

    from app import models
    from app.maps import layers
    from app.risk.render import encode_png
    from app.storage import Storage

    storage = Storage(settings.files_dir)
    n = probs.shape[0] if probs is not None else 24
    values = {"mask_sha256": storage.put("mask", encode_png(np.full(shape, grass, np.uint8))),
              "class_shares": [1.0 if c == grass else 0.0 for c in range(n)],
              "probs_sha256": storage.put("probs", layers.encode_probs(probs)) if probs is not None else None}
    engine = make_engine(settings.database_url)
    try:
        with make_session_factory(engine)() as session:
            session.execute(update(models.Prediction).where(models.Prediction.id == pred_id).values(**values))
            session.commit()
    finally:
        engine.dispose()


def synthetic_rgb(width: int = 300, height: int = 200) -> np.ndarray:
    """Smooth structured test image (not noise)."""
    y, x = np.mgrid[0:height, 0:width]
    img = np.stack([(x * 0.8) % 256, (y * 1.2) % 256, ((x + y) * 0.5) % 256], axis=2)
    return img.astype(np.uint8)


def variant(rgb: np.ndarray, k: int) -> np.ndarray:
    """``rgb`` with its top-left pixel nudged by ``k``: another file (a flight refuses the same file twice), the
    same picture to any test that looks at it."""
    out = rgb.copy()
    out[0, 0] = (out[0, 0].astype(int) + k * 37) % 256
    return out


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
        config = uvicorn.Config(create_app(settings), host="127.0.0.1", port=self.port, log_level="warning",
                                **proxy_options(settings))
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
    """httpx on the live server as an analyst (API token)."""
    with httpx.Client(base_url=live_server.url, timeout=30, headers=bearer("analyst")) as c:
        yield c


LITE0_W, LITE0_H = 96, 64
"""The input size of :func:`lite0_model` (retraining tests)."""


@pytest.fixture(scope="session")
def lite0_model(tmp_path_factory) -> Path:
    """A fine-tunable model (untrained lite0-segformer, LITE0_W x LITE0_H) exported to ONNX with its card."""
    torch = pytest.importorskip("torch")

    from app.ml.architectures import build_model
    from app.ml.model_card import write_card
    from app.training.export import build_card, export_onnx

    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("lite0") / "lite0.onnx"
    export_onnx(build_model("lite0-segformer", 24, pretrained=False).eval(), path, LITE0_H, LITE0_W)
    write_card(build_card(path, "lite0-segformer", "lite0-test", "1", LITE0_W, LITE0_H), path)
    return path


def accepted_labels(c, n: int = 2) -> int:
    """On client ``c`` (TestClient or httpx.Client): a flight of ``n`` images, each predicted, corrected (grass,
    a paved band, a person) by the annotator and accepted by the analyst; returns the flight id."""
    from app.risk.render import encode_png

    analyst, annotator = bearer("analyst"), bearer("annotator")
    w, h = LITE0_W * 2, LITE0_H * 2
    flight = c.post("/api/flights", json={"name": "retrain"}, headers=analyst).json()["id"]
    for seed in range(n):
        rgb = np.roll(synthetic_rgb(w, h), 17 * seed, axis=0)
        (item,) = c.post(f"/api/flights/{flight}/media", headers=analyst,
                         files=[("files", (f"{seed}.png", encode(rgb, "PNG"), "image/png"))]).json()
        assert wait_job(lambda p: c.get(p, headers=analyst), item["prediction"]["job"]["id"])["status"] == "done"
        ids = np.full((h, w), 3, np.uint8)
        ids[40:70, :] = 1
        ids[10:20, 10:20] = 15
        r = c.post(f"/api/media/{item['id']}/labels", data={"parent": f"prediction:{item['prediction']['id']}"},
                   files={"mask": ("m.png", encode_png(ids), "image/png")}, headers=annotator)
        assert r.status_code == 201, r.text
        c.post(f"/api/labels/{r.json()['id']}/submit", headers=annotator)
        assert c.post(f"/api/labels/{r.json()['id']}/review", json={"decision": "accept"},
                      headers=analyst).json()["status"] == "accepted"
    return flight
