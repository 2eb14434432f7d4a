"""A throwaway PostgreSQL server for the tests: ``initdb`` into a temporary folder and ``pg_ctl start`` on a
Unix socket only (no TCP port), from the server binaries on PATH or Debian's ``/usr/lib/postgresql/N/bin``.

PostgreSQL refuses to run as root, so under root (CI) the folder is given to the ``postgres`` user (which
Debian's ``postgresql`` package creates) and the binaries run through ``runuser``. Durability is switched off
(``fsync``, ``synchronous_commit``): the data is thrown away at the end. The C locale keeps text ordering
byte-wise, like SQLite's.

``GROUNDRISK_TEST_POSTGRES_URL`` (a ``postgresql+psycopg://`` URL of a role that may create databases) makes
:func:`databases` use that server instead.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager, nullcontext
from pathlib import Path

import pytest
from sqlalchemy import create_engine, text
from sqlalchemy.engine import URL, make_url

EXISTING_SERVER_ENV = "GROUNDRISK_TEST_POSTGRES_URL"
WEB_TESTS_ON_POSTGRES = os.environ.get("GROUNDRISK_TEST_DATABASE", "sqlite") == "postgresql"
"""``GROUNDRISK_TEST_DATABASE=postgresql``: the web fixtures use PostgreSQL (``make test-postgres``)."""


def find_bindir() -> Path | None:
    """The folder holding ``initdb`` and ``pg_ctl``: PATH first, then the newest Debian version."""
    on_path = shutil.which("initdb")
    if on_path and shutil.which("pg_ctl"):
        return Path(on_path).resolve().parent
    debian = sorted(Path("/usr/lib/postgresql").glob("*/bin/initdb"), key=lambda p: int(p.parent.parent.name)
                    if p.parent.parent.name.isdigit() else 0)
    return debian[-1].parent if debian else None


def need_postgres() -> Path:
    """The binaries' folder; without one, skip on a developer machine, fail in CI (``CI`` set) or when the web
    tests were asked to run on PostgreSQL."""
    bindir = find_bindir()
    if bindir is None:
        if os.environ.get("CI") or WEB_TESTS_ON_POSTGRES:
            pytest.fail("PostgreSQL server binaries (Debian package postgresql) are required here")
        pytest.skip("no PostgreSQL server binaries (initdb, pg_ctl) found")
    return bindir


@contextmanager
def throwaway_server(bindir: Path) -> Iterator[URL]:
    """Start a fresh server, yield the URL of its ``postgres`` database (superuser ``postgres``), stop it."""
    root = Path(tempfile.mkdtemp(prefix="groundrisk-pg-"))
    as_user: list[str] = []
    if os.geteuid() == 0:
        shutil.chown(root, "postgres", "postgres")
        as_user = ["runuser", "-u", "postgres", "--"]
    data, log = root / "data", root / "server.log"
    port = 5432  # the socket lives in its own folder, so the number cannot clash
    options = (f"-k {root} -c listen_addresses='' -p {port} -c fsync=off -c synchronous_commit=off "
               "-c full_page_writes=off -c max_connections=200")
    try:
        for command in (["initdb", "-D", str(data), "-U", "postgres", "-A", "trust", "-E", "UTF8", "--locale=C",
                         "--no-sync"],
                        ["pg_ctl", "-D", str(data), "-o", options, "-l", str(log), "-w", "-t", "60", "start"]):
            done = subprocess.run([*as_user, str(bindir / command[0]), *command[1:]], capture_output=True, text=True)
            if done.returncode:
                raise RuntimeError(f"{command[0]} failed: {done.stderr}\n{log.read_text() if log.exists() else ''}")
        try:
            yield URL.create("postgresql+psycopg", username="postgres", database="postgres",
                             query={"host": str(root), "port": str(port)})
        finally:
            subprocess.run([*as_user, str(bindir / "pg_ctl"), "-D", str(data), "-m", "immediate", "-w", "stop"],
                           capture_output=True)
    finally:
        shutil.rmtree(root, ignore_errors=True)


class Databases:
    """Creates databases on one server through its maintenance database; their names start with this
    process's id, so test sessions sharing a server do not collide."""

    def __init__(self, server: URL):
        self.server = server
        self.engine = create_engine(server, isolation_level="AUTOCOMMIT")
        self.created: list[str] = []

    def create(self, name: str, template: str | None = None) -> str:
        """``CREATE DATABASE [TEMPLATE template]`` (a file-level copy: fast); returns its URL."""
        name = f"p{os.getpid()}_{name}"
        with self.engine.connect() as conn:
            conn.execute(text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))
            conn.execute(text(f'CREATE DATABASE "{name}"' + (f' TEMPLATE "{template}"' if template else "")))
        self.created.append(name)
        return self.server.set(database=name).render_as_string(hide_password=False)

    def drop_all(self) -> None:
        with self.engine.connect() as conn:
            for name in reversed(self.created):
                conn.execute(text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))
        self.created.clear()


@contextmanager
def databases() -> Iterator[Databases]:
    """Databases on ``GROUNDRISK_TEST_POSTGRES_URL``'s server (dropped at the end), else on a throwaway server
    (stopped at the end: dropping each database would cost a checkpoint)."""
    existing = os.environ.get(EXISTING_SERVER_ENV)
    with nullcontext(make_url(existing)) if existing else throwaway_server(need_postgres()) as url:
        made = Databases(url)
        try:
            yield made
        finally:
            if existing:
                made.drop_all()
            made.engine.dispose()
