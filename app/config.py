"""One Settings object for the web app, built from keyword overrides (CLI flags) and ``GROUNDRISK_*`` env.

Every field is documented in :data:`SETTINGS_HELP` (a test holds that); :meth:`Settings.from_env` is
the only constructor the CLI and ``create_app`` use. Nothing is read at import time.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field, fields, replace
from pathlib import Path

from app.imaging import DEFAULT_MAX_PIXELS

SETTINGS_HELP = {
    "host": "GROUNDRISK_HOST: address the server binds to (default 127.0.0.1)",
    "port": "GROUNDRISK_PORT: TCP port (default 8000)",
    "data_dir": "GROUNDRISK_DATA_DIR: folder for the database and all stored files (default ./data)",
    "database_url": "GROUNDRISK_DATABASE_URL: SQLAlchemy URL (default sqlite:///DATA_DIR/groundrisk.sqlite3; "
                    "or postgresql+psycopg://USER:PASSWORD@HOST/DB)",
    "model": "GROUNDRISK_MODEL: ONNX model file (default: the shipped model, if installed)",
    "threads": "GROUNDRISK_THREADS: inference threads (default: min(CPU cores, 8))",
    "max_upload_bytes": "GROUNDRISK_MAX_UPLOAD_BYTES: largest accepted file (default 100 MB)",
    "max_pixels": f"GROUNDRISK_MAX_PIXELS: largest accepted image in pixels (default {DEFAULT_MAX_PIXELS})",
    "max_request_bytes": "GROUNDRISK_MAX_REQUEST_BYTES: largest request body, all files together (default 512 MB)",
    "max_json_bytes": "GROUNDRISK_MAX_JSON_BYTES: largest body of a route that takes JSON (default 1 MiB; url-encoded "
                      "forms such as the login take 64 KiB, label masks 64 MiB)",
    "body_timeout_s": "GROUNDRISK_BODY_TIMEOUT_S: seconds a request body may pause before the request is ended with "
                      "408 (default 20)",
    "inference_rate_per_minute": "GROUNDRISK_INFERENCE_RATE_PER_MINUTE: inference requests a user may make "
                                 "per minute, sustained (default 30)",
    "inference_burst": "GROUNDRISK_INFERENCE_BURST: inference requests a user may make at once (default 10)",
    "session_hours": "GROUNDRISK_SESSION_HOURS: how long a browser login lasts (default 12)",
    "login_max_failures": "GROUNDRISK_LOGIN_MAX_FAILURES: failed logins for one username from one address after "
                          "which further attempts are refused with 429 (default 5)",
    "login_window_s": "GROUNDRISK_LOGIN_WINDOW_S: seconds a failed login counts towards "
                      "GROUNDRISK_LOGIN_MAX_FAILURES (default 900)",
    "admin_password": "GROUNDRISK_ADMIN_PASSWORD: on first start with no users, create user 'admin' with this "
                      "password (default: none; the console says how to create one)",
    "max_video_seconds": "GROUNDRISK_MAX_VIDEO_SECONDS: longest accepted video in seconds (default 600)",
    "queue": "GROUNDRISK_QUEUE: who runs background jobs: 'embedded' (a thread in the server, default) or 'celery' "
             "(`groundrisk worker` processes fed through GROUNDRISK_BROKER_URL; see app/tasks.py)",
    "broker_url": "GROUNDRISK_BROKER_URL: Celery broker of GROUNDRISK_QUEUE=celery (default redis://127.0.0.1:6379/0)",
    "worker_concurrency": "GROUNDRISK_WORKER_CONCURRENCY: jobs one `groundrisk worker` runs at once (default 1)",
    "sweep_s": "GROUNDRISK_SWEEP_S: seconds between a `groundrisk worker`'s sweeps for lost messages and dead "
               "workers' jobs (default 60)",
    "trusted_proxies": "GROUNDRISK_TRUSTED_PROXIES: comma-separated addresses of reverse proxies whose "
                       "X-Forwarded-For/-Proto headers are believed (default: none, so clients cannot choose the "
                       "address the login throttle and the audit trail see)",
    "training_data": "GROUNDRISK_TRAINING_DATA: SDD-layout base set (images/, labels/, train.txt) that retraining "
                     "mixes with the accepted labels (default ../shared/data/sdd; without train.txt: labels only)",
    "stale_s": "GROUNDRISK_STALE_S: seconds without a heartbeat (one per image job stage, one per video frame) "
               "after which a running job's worker counts as dead and the sweep re-queues it (default 300)",
}


QUEUES = ("embedded", "celery")


class SettingsError(ValueError):
    """A setting with a value that cannot be used; the message names the variable."""


@dataclass(frozen=True)
class Settings:
    host: str = "127.0.0.1"
    port: int = 8000
    data_dir: Path = Path("data")
    database_url: str = ""
    model: Path | None = None
    threads: int | None = None
    max_upload_bytes: int = 100 * 1024 * 1024
    max_pixels: int = DEFAULT_MAX_PIXELS
    max_request_bytes: int = 512 * 1024 * 1024
    max_json_bytes: int = 1024 * 1024
    body_timeout_s: float = 20.0
    inference_rate_per_minute: int = 30
    inference_burst: int = 10
    session_hours: int = 12
    login_max_failures: int = 5
    login_window_s: float = 900.0
    admin_password: str = field(default="", repr=False)
    max_video_seconds: float = 600.0
    queue: str = "embedded"
    broker_url: str = "redis://127.0.0.1:6379/0"
    worker_concurrency: int = 1
    sweep_s: float = 60.0
    stale_s: float = 300.0
    trusted_proxies: str = ""
    training_data: Path = Path("../shared/data/sdd")

    @property
    def files_dir(self) -> Path:
        return self.data_dir / "files"

    @property
    def temp_dir(self) -> Path:
        """Where request bodies spool (unnamed temp files: nothing stays behind)."""
        return self.data_dir / "tmp"

    @classmethod
    def from_env(cls, env: dict[str, str] | None = None, **overrides: object) -> Settings:
        """Defaults < ``GROUNDRISK_<FIELD>`` environment variables < keyword overrides that are not None."""
        env = os.environ if env is None else env
        values: dict[str, object] = {}
        for f in fields(cls):
            raw = env.get(f"GROUNDRISK_{f.name.upper()}")
            if raw not in (None, ""):
                values[f.name] = raw
            if overrides.get(f.name) is not None:
                values[f.name] = overrides[f.name]
        unknown = set(overrides) - {f.name for f in fields(cls)}
        if unknown:
            raise SettingsError(f"unknown settings: {', '.join(sorted(unknown))}")
        settings = cls(**{k: _coerce(k, v) for k, v in values.items()})
        if not settings.database_url:
            settings = replace(settings, database_url=f"sqlite:///{settings.data_dir.resolve() / 'groundrisk.sqlite3'}")
        return settings


def _coerce(name: str, value: object) -> object:
    """Turn an env string (or a CLI value) into the field's type, with a message naming the variable."""
    try:
        if name in ("port", "threads", "max_upload_bytes", "max_pixels", "max_request_bytes",
                    "max_json_bytes", "inference_rate_per_minute", "inference_burst", "session_hours",
                    "worker_concurrency",
                    "login_max_failures"):
            number = int(value)  # type: ignore[arg-type]
            if number < (0 if name == "port" else 1):
                raise ValueError("must be positive")
            return number
        if name in ("max_video_seconds", "sweep_s", "stale_s", "login_window_s", "body_timeout_s"):
            seconds = float(value)  # type: ignore[arg-type]
            if not seconds > 0:
                raise ValueError("must be positive")
            return seconds
        if name == "queue" and value not in QUEUES:
            raise ValueError(f"must be one of {', '.join(QUEUES)}")
        if name in ("data_dir", "model", "training_data"):
            return Path(value).expanduser()  # type: ignore[arg-type]
        return str(value)
    except (TypeError, ValueError) as exc:
        raise SettingsError(f"GROUNDRISK_{name.upper()}={value!r}: {exc}") from exc
