"""The web app: ``create_app(settings)`` (migrate, seed, load the model once, start the worker) and
``run_server(settings)`` for ``groundrisk serve``. Errors are always JSON ``{"detail": ...}`` under /api."""

from __future__ import annotations

import logging
from contextlib import asynccontextmanager
from pathlib import Path

import jinja2
from fastapi import FastAPI
from fastapi.staticfiles import StaticFiles
from fastapi.templating import Jinja2Templates

import app
from app.config import Settings
from app.db import make_engine, make_session_factory, upgrade
from app.deps import AppState
from app.error_pages import install_handlers
from app.jobs.queue import make_queue, temp_grace_s
from app.reporting import install_filters
from app.routes import (
    audit,
    auth,
    docs,
    flights,
    geo,
    health,
    jobs,
    labels,
    media,
    model_versions,
    pages,
    reports,
    risk_tables,
    setup,
    tiles,
    video,
)
from app.security import SecurityMiddleware, warm_routes
from app.services import accounts, stored_files
from app.services import audit as audit_service
from app.services import model_versions as model_version_service
from app.services import risk_tables as risk_table_service
from app.services.denials import DenialLog
from app.services.first_run import FirstRun
from app.services.predictions import ModelHandle
from app.services.signing import Signer
from app.storage import Storage

ROOT = Path(__file__).resolve().parent.parent
START_CHECK_EVENTS = 5000
"""The newest audit events whose hash chain is checked at every start (`groundrisk audit verify`: all)."""
log = logging.getLogger(__name__)


def _first_admin(session_factory, settings: Settings) -> FirstRun:
    """With no users: create 'admin' from GROUNDRISK_ADMIN_PASSWORD, or print the one-time code of the first-run
    setup page (/setup) and how to create an admin with the CLI instead."""
    with session_factory() as session:
        if not accounts.count_users(session) and settings.admin_password:
            accounts.create_user(session, username="admin", role="admin", password=settings.admin_password,
                                 actor="GROUNDRISK_ADMIN_PASSWORD")
            log.warning("created user 'admin' from GROUNDRISK_ADMIN_PASSWORD")
        first_run = FirstRun.at_start(session)
    if first_run.code is None:
        return first_run
    msg = (f"first run: no account yet. Open http://{settings.host}:{settings.port}/setup and enter the one-time "
           f"code {first_run.code} to create the administrator (or create one with `groundrisk user create admin "
           "--role admin`, or start with GROUNDRISK_ADMIN_PASSWORD set)")
    log.warning(msg)
    print(msg, flush=True)
    return first_run


def create_app(settings: Settings) -> FastAPI:
    @asynccontextmanager
    async def lifespan(api: FastAPI):
        settings.data_dir.mkdir(parents=True, exist_ok=True)
        upgrade(settings.database_url, files_dir=settings.files_dir)
        engine = make_engine(settings.database_url)
        session_factory = make_session_factory(engine)
        audit_service.key_sessions(session_factory, settings.data_dir)  # the audit chain's HMAC key, outside the db
        with session_factory() as session:
            risk_table_service.seed_default(session)
        first_run = _first_admin(session_factory, settings)
        storage = Storage(settings.files_dir)
        storage.sweep_temp(temp_grace_s(settings))  # a crash mid-write leaves a hidden temp file, no row
        with session_factory() as session:  # a crash between a file's write and its row's commit: a file, no row
            stored_files.sweep_orphans(session, storage)
        with session_factory() as session:
            chain = audit_service.verify_chain(session, newest=START_CHECK_EVENTS)
        if not chain["ok"]:
            log.error("AUDIT TRAIL BROKEN at event %s: %s (run `groundrisk audit verify`)", chain["broken_at"],
                      chain["reason"])
        model = ModelHandle.load(settings)
        with session_factory() as session:
            model_version_service.sync(session, model, settings.threads)
        log.info("model: %s", model.status)
        worker = make_queue(settings, session_factory, storage, model)  # the embedded worker, or Celery's side
        denials = DenialLog(session_factory)
        signer = Signer(settings.data_dir / "signing")  # made at first start; reports are signed with it
        api.state.groundrisk = AppState(settings, session_factory, storage, model, worker, denials, signer, chain,
                                        first_run)
        worker.start()
        try:
            yield
        finally:
            worker.stop()
            denials.flush()
            engine.dispose()

    api = FastAPI(title="groundrisk", version=app.__version__, lifespan=lifespan, docs_url=None, redoc_url=None,
                  description="Per-pixel ground-risk maps from nadir aerial images: upload, review, tune risk tables.")
    env = install_filters(jinja2.Environment(loader=jinja2.FileSystemLoader(ROOT / "templates"), autoescape=True))
    api.state.templates = Jinja2Templates(env=env, context_processors=[pages.base_context])
    api.mount("/static", StaticFiles(directory=ROOT / "static"), name="static")
    api.mount(docs.ASSETS, docs.assets(), name="docs-assets")
    api.add_middleware(SecurityMiddleware)  # login, app.policy roles, CSRF, rate limits, security headers
    for module in (docs, health, auth, setup, audit, flights, geo, media, tiles, jobs, risk_tables, video, reports,
                   labels, model_versions, pages):
        api.include_router(module.router)
    install_handlers(api)
    warm_routes(api)
    return api


def run_server(settings: Settings) -> None:
    """Serve on ``settings.host:port`` until interrupted (migrations run at start-up)."""
    import uvicorn

    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    logging.getLogger("alembic.runtime.plugins").setLevel(logging.WARNING)
    uvicorn.run(create_app(settings), host=settings.host, port=settings.port, log_level="info",
                **proxy_options(settings))


def proxy_options(settings: Settings) -> dict:
    """uvicorn's proxy-header options: forwarded headers only from ``GROUNDRISK_TRUSTED_PROXIES`` (uvicorn's own
    default would trust them from loopback, letting any local client pick its address)."""
    trusted = settings.trusted_proxies.strip()
    return {"proxy_headers": bool(trusted), "forwarded_allow_ips": trusted or ""}
