"""One Settings object for the web app, built from keyword overrides (CLI flags) and ``GROUNDRISK_*`` env.

Every field is documented in :data:`SETTINGS_HELP` (a test holds that); :meth:`Settings.from_env` is
the only constructor the CLI and ``create_app`` use. Nothing is read at import time.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, fields, replace
from pathlib import Path

from app.imaging import DEFAULT_MAX_PIXELS

SETTINGS_HELP = {
    "host": "GROUNDRISK_HOST: address the server binds to (default 127.0.0.1)",
    "port": "GROUNDRISK_PORT: TCP port (default 8000)",
    "data_dir": "GROUNDRISK_DATA_DIR: folder for the database and all stored files (default ./data)",
    "database_url": "GROUNDRISK_DATABASE_URL: SQLAlchemy URL (default sqlite:///DATA_DIR/groundrisk.sqlite3)",
    "model": "GROUNDRISK_MODEL: ONNX model file (default: the shipped model, if installed)",
    "threads": "GROUNDRISK_THREADS: inference threads (default: min(CPU cores, 8))",
    "max_upload_bytes": "GROUNDRISK_MAX_UPLOAD_BYTES: largest accepted file (default 100 MB)",
    "max_pixels": f"GROUNDRISK_MAX_PIXELS: largest accepted image in pixels (default {DEFAULT_MAX_PIXELS})",
}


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

    @property
    def files_dir(self) -> Path:
        return self.data_dir / "files"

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
        if name in ("port", "threads", "max_upload_bytes", "max_pixels"):
            number = int(value)  # type: ignore[arg-type]
            if number < (0 if name == "port" else 1):
                raise ValueError("must be positive")
            return number
        if name in ("data_dir", "model"):
            return Path(value).expanduser()  # type: ignore[arg-type]
        return str(value)
    except (TypeError, ValueError) as exc:
        raise SettingsError(f"GROUNDRISK_{name.upper()}={value!r}: {exc}") from exc
