"""Database engine and sessions: SQLite pragmas (WAL, foreign keys, busy timeout) and Alembic upgrades.

SQLite is the default; PostgreSQL (``postgresql+psycopg://``) runs the same migrations, which are
dialect-aware where the two differ (triggers). Engines are made on demand (never at import time).
:func:`upgrade` is what ``groundrisk db upgrade`` and the server's start-up both run.
"""

from __future__ import annotations

from pathlib import Path

from sqlalchemy import Engine, create_engine, event
from sqlalchemy.engine import make_url
from sqlalchemy.orm import DeclarativeBase, Session, sessionmaker

MIGRATIONS_DIR = Path(__file__).resolve().parent.parent / "migrations"

MAX_ROW_ID = 2**31 - 1
"""The largest primary key a row can have (the tables' ids are ``INTEGER``: 32 bits on PostgreSQL)."""


class Base(DeclarativeBase):
    """Declarative base of every ORM table (``app.models``)."""


def _sqlite_pragmas(dbapi_conn, _record) -> None:
    cur = dbapi_conn.cursor()
    cur.execute("PRAGMA journal_mode=WAL")
    cur.execute("PRAGMA foreign_keys=ON")
    cur.execute("PRAGMA busy_timeout=5000")
    cur.execute("PRAGMA synchronous=NORMAL")
    cur.close()


def get_row(session: Session, model: type, value: object):
    """The row of ``model`` whose primary key is ``value``, None when there is none or ``value`` cannot be one
    (not an int, a bool, or outside 1..:data:`MAX_ROW_ID`): for ids read from a document a client sent back,
    such as a report to verify, which would otherwise overflow the database driver."""
    if not isinstance(value, int) or isinstance(value, bool) or not 1 <= value <= MAX_ROW_ID:
        return None
    return session.get(model, value)


def make_engine(database_url: str) -> Engine:
    """An engine for ``database_url``; SQLite files get their folder created and the pragmas above."""
    url = make_url(database_url)
    if url.drivername == "postgresql":  # SQLAlchemy's default driver would be psycopg2; psycopg (3) is installed
        url = url.set(drivername="postgresql+psycopg")
    if url.get_backend_name() != "sqlite":
        return create_engine(url, pool_pre_ping=True)
    if url.database and url.database != ":memory:":
        Path(url.database).parent.mkdir(parents=True, exist_ok=True)
    engine = create_engine(url, connect_args={"check_same_thread": False, "timeout": 5})
    event.listen(engine, "connect", _sqlite_pragmas)
    return engine


def make_session_factory(engine: Engine) -> sessionmaker[Session]:
    return sessionmaker(engine, expire_on_commit=False)


def upgrade(database_url: str, revision: str = "heads", files_dir: Path | None = None) -> None:
    """Apply Alembic migrations up to ``revision`` (default every head; creates the SQLite file if needed);
    ``files_dir``: the stored files, for data migrations that read them (0015: frame file sizes)."""
    from alembic import command
    from alembic.config import Config

    cfg = Config()
    cfg.set_main_option("script_location", str(MIGRATIONS_DIR))
    cfg.attributes["engine"] = make_engine(database_url)
    cfg.attributes["files_dir"] = files_dir
    try:
        command.upgrade(cfg, revision)
    finally:
        cfg.attributes["engine"].dispose()
    owner_only(database_url)


def owner_only(database_url: str) -> None:
    """A SQLite database (password hashes, tokens' hashes, the audit trail) readable by its owner only."""
    url = make_url(database_url)
    if url.get_backend_name() == "sqlite" and url.database and url.database != ":memory:":
        for suffix in ("", "-wal", "-shm"):
            path = Path(url.database + suffix)
            if path.exists():
                path.chmod(0o600)
