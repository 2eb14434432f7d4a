"""One Settings object for the web app, built from keyword overrides (CLI flags) and ``GROUNDRISK_*`` env.

Each setting is declared once, as a field with its default, help text and checks (:func:`setting`);
:data:`SETTINGS_HELP` and the coercion of environment strings are derived from those fields.
:meth:`Settings.from_env` is the only constructor the CLI and ``create_app`` use. Nothing is read at import
time.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import get_args, get_type_hints
from urllib.parse import urlsplit

from app.errors import DomainError
from app.imaging import DEFAULT_MAX_PIXELS
from app.ml.views import VIEW_NAMES

QUEUES = ("embedded", "celery")


class SettingsError(DomainError, ValueError):
    """A setting with a value that cannot be used; the message names the variable."""


def setting(default: object, help: str, *, minimum: int | None = None, positive: bool = False,
            choices: tuple[str, ...] = (), secret: bool = False):
    """A Settings field, declared once: its default, its help text (``GROUNDRISK_<NAME>: help``), and the checks
    :func:`_coerce` applies (an integer's inclusive ``minimum``, a ``positive`` number, a string's ``choices``)."""
    return field(default=default, repr=not secret,
                 metadata={"help": help, "minimum": minimum, "positive": positive, "choices": choices})


@dataclass(frozen=True)
class Settings:
    host: str = setting("127.0.0.1", "address the server binds to (default 127.0.0.1)")
    port: int = setting(8000, "TCP port (default 8000)", minimum=0)
    data_dir: Path = setting(Path("data"), "folder for the database and all stored files (default ./data)")
    database_url: str = setting("", "SQLAlchemy URL (default sqlite:///DATA_DIR/groundrisk.sqlite3; or "
                                    "postgresql+psycopg://USER:PASSWORD@HOST/DB)")
    model: Path | None = setting(None, "ONNX model file (default: the shipped model, if installed)")
    threads: int | None = setting(None, "inference threads (default: min(CPU cores, 8))", minimum=1)
    views: str = setting("none", "test-time views per network input: 'none' (default), 'flips' (4 passes) or 'd8' "
                                 "(8 passes: flips and transposes, averaged); more accurate, slower in proportion "
                                 "(docs/inference.md, Test-time views)", choices=VIEW_NAMES)
    max_upload_bytes: int = setting(100 * 1024 * 1024, "largest accepted file (default 100 MB)", minimum=1)
    max_pixels: int = setting(DEFAULT_MAX_PIXELS, f"largest accepted image in pixels (default {DEFAULT_MAX_PIXELS})",
                              minimum=1)
    max_ortho_bytes: int = setting(2 * 1024 * 1024 * 1024, "largest accepted orthomosaic file (a georeferenced "
                                   "GeoTIFF, streamed to disk; default 2 GiB; GROUNDRISK_MAX_REQUEST_BYTES bounds "
                                   "the whole request too)", minimum=1)
    max_ortho_pixels: int = setting(1_000_000_000, "largest accepted orthomosaic in pixels (default 1 Gpx)",
                                    minimum=1)
    ortho_min_pixels: int = setting(4_000_000, "a georeferenced GeoTIFF of more pixels than this is stored as an "
                                    "orthomosaic (run window by window, shown through tiles); smaller ones as an "
                                    "image (default 4 Mpx; 0: every one)", minimum=0)
    ortho_window_px: int = setting(2048, "an orthomosaic is run in core windows of this many px, each with its "
                                   "context margin (default 2048)", minimum=256)
    max_request_bytes: int = setting(512 * 1024 * 1024, "largest request body, all files together (default 512 MB)",
                                     minimum=1)
    max_json_bytes: int = setting(1024 * 1024, "largest body of a route that takes JSON (default 1 MiB; url-encoded "
                                               "forms such as the login take 64 KiB, label masks 64 MiB)", minimum=1)
    body_timeout_s: float = setting(20.0, "seconds a request body may pause before the request is ended with 408 "
                                          "(default 20)", positive=True)
    inference_rate_per_minute: int = setting(30, "inference requests a user may make per minute, sustained "
                                                 "(default 30)", minimum=1)
    inference_burst: int = setting(10, "inference requests a user may make at once (default 10)", minimum=1)
    session_hours: int = setting(12, "how long a browser login lasts (default 12)", minimum=1)
    login_max_failures: int = setting(5, "failed logins for one username from one address after which further "
                                         "attempts are refused with 429 (default 5)", minimum=1)
    login_window_s: float = setting(900.0, "seconds a failed login counts towards GROUNDRISK_LOGIN_MAX_FAILURES "
                                           "(default 900)", positive=True)
    admin_password: str = setting("", "on first start with no users, create user 'admin' with this password "
                                      "(default: none; the console says how to create one)", secret=True)
    max_video_seconds: float = setting(600.0, "longest accepted video in seconds (default 600)", positive=True)
    queue: str = setting("embedded", "who runs background jobs: 'embedded' (threads in the server, default) or "
                                     "'celery' (`groundrisk worker` processes fed through GROUNDRISK_BROKER_URL; "
                                     "see app/jobs/celery_tasks.py)", choices=QUEUES)
    broker_url: str = setting("redis://127.0.0.1:6379/0", "Celery broker of GROUNDRISK_QUEUE=celery "
                                                           "(default redis://127.0.0.1:6379/0)")
    worker_concurrency: int = setting(1, "jobs one `groundrisk worker` runs at once (default 1)", minimum=1)
    sweep_s: float = setting(60.0, "seconds between a `groundrisk worker`'s sweeps for lost messages and dead "
                                   "workers' jobs (default 60)", positive=True)
    stale_s: float = setting(300.0, "seconds without a heartbeat (one per image job stage, one per video frame, "
                                    "at least one a minute for a retrain) after which a running job's worker counts "
                                    "as dead and the sweep re-queues it (default 300)", positive=True)
    trusted_proxies: str = setting("", "comma-separated addresses of reverse proxies whose X-Forwarded-For/-Proto "
                                       "headers are believed (default: none, so clients cannot choose the address "
                                       "the login throttle and the audit trail see)")
    basemap_url: str = setting("", "tile URL of the flight map's basemap, e.g. "
                                   "https://tile.example.org/{z}/{x}/{y}.png (default: none: footprints on a blank "
                                   "ground with a scale bar); its origin is allowed to serve images by the CSP")
    training_data: Path = setting(Path("../shared/data/sdd"), "SDD-layout base set (images/, labels/, train.txt) "
                                  "that retraining mixes with the accepted labels (default ../shared/data/sdd; "
                                  "without train.txt: labels only)")

    def __post_init__(self) -> None:
        if self.basemap_url:
            basemap_origin(self.basemap_url)

    @property
    def basemap_origin(self) -> str | None:
        """The basemap's scheme://host[:port] (what the CSP lets serve images), None without a basemap."""
        return basemap_origin(self.basemap_url) if self.basemap_url else None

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


def basemap_origin(url: str) -> str:
    """The origin of a basemap tile URL; SettingsError unless it is http(s) with {z}, {x} and {y}."""
    parts = urlsplit(url)
    if parts.scheme not in ("http", "https") or not parts.netloc or not all(k in url for k in ("{z}", "{x}", "{y}")):
        raise SettingsError(f"GROUNDRISK_BASEMAP_URL={url!r}: must be an http(s) tile URL with {{z}}, {{x}} and {{y}}")
    return f"{parts.scheme}://{parts.netloc}"


def _coerce(name: str, value: object) -> object:
    """Turn an env string (or a CLI value) into the field's declared type and check it against the field's
    ``minimum`` / ``choices``, with a message naming the variable."""
    f = _FIELDS[name]
    kind, checks = _TYPES[name], f.metadata
    try:
        if kind in (int, float):
            number = kind(value)  # type: ignore[call-arg]
            if checks["positive"] and not number > 0:
                raise ValueError("must be positive")
            if checks["minimum"] is not None and number < checks["minimum"]:
                raise ValueError("must be positive" if checks["minimum"] == 1 else
                                 f"must be at least {checks['minimum']}")
            return number
        if kind is Path:
            return Path(value).expanduser()  # type: ignore[arg-type]
        if checks["choices"] and value not in checks["choices"]:
            raise ValueError(f"must be one of {', '.join(checks['choices'])}")
        return str(value)
    except (TypeError, ValueError) as exc:
        raise SettingsError(f"GROUNDRISK_{name.upper()}={value!r}: {exc}") from exc


_FIELDS = {f.name: f for f in fields(Settings)}
_TYPES = {name: next(t for t in (int, float, Path, str) if t in get_args(hint) or t is hint)
          for name, hint in get_type_hints(Settings).items()}
"""Each field's value type (``int | None`` is int, ``Path | None`` is Path)."""

SETTINGS_HELP = {f.name: f"GROUNDRISK_{f.name.upper()}: {f.metadata['help']}" for f in fields(Settings)}
"""Every setting's help line, from its one declaration (the CLI prints them)."""
