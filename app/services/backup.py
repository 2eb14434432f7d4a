"""Backup and restore of one installation: the SQLite database (online backup API, consistent while the
server runs) and the files dir, in one ``.tar.gz`` with a manifest. A PostgreSQL installation is refused
with a message pointing to ``pg_dump``.

Restore refuses a non-empty data dir unless ``force``; archive members are checked (no absolute paths,
no '..', no links) before anything is written.
"""

from __future__ import annotations

import io
import json
import shutil
import sqlite3
import tarfile
import tempfile
import time
from pathlib import Path, PurePosixPath

from sqlalchemy.engine import make_url

DB_MEMBER = "groundrisk.sqlite3"
FILES_MEMBER = "files"
MANIFEST = "manifest.json"


class BackupError(Exception):
    """A backup or restore that cannot be done; the message says why."""


def _sqlite_path(database_url: str) -> Path:
    url = make_url(database_url)
    if url.get_backend_name() == "postgresql":
        raise BackupError("backup and restore handle SQLite installations; on PostgreSQL use pg_dump/pg_restore "
                          "for the database and copy the files dir alongside")
    if url.get_backend_name() != "sqlite" or not url.database or url.database == ":memory:":
        raise BackupError(f"backup needs a SQLite file database, not {url.render_as_string(hide_password=True)}")
    return Path(url.database)


def backup(database_url: str, files_dir: Path, out: Path) -> dict:
    """Write ``out`` (.tar.gz); returns the manifest (file count, bytes, time)."""
    db = _sqlite_path(database_url)
    if not db.is_file():
        raise BackupError(f"{db}: no database to back up")
    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        copy = Path(tmp) / DB_MEMBER
        src, dst = sqlite3.connect(db), sqlite3.connect(copy)
        try:
            src.backup(dst)
        finally:
            dst.close()
            src.close()
        files = sorted(p for p in files_dir.rglob("*") if p.is_file() and not p.name.endswith(".tmp")) \
            if files_dir.is_dir() else []
        manifest = {"created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "files": len(files),
                    "bytes": sum(p.stat().st_size for p in files)}
        partial = out.with_name(out.name + ".partial")
        with tarfile.open(partial, "w:gz") as tar:
            data = json.dumps(manifest).encode()
            info = tarfile.TarInfo(MANIFEST)
            info.size = len(data)
            tar.addfile(info, io.BytesIO(data))
            tar.add(copy, DB_MEMBER)
            for p in files:
                tar.add(p, f"{FILES_MEMBER}/{p.relative_to(files_dir).as_posix()}")
        partial.replace(out)
    return manifest


def _check_members(tar: tarfile.TarFile) -> list[tarfile.TarInfo]:
    members = tar.getmembers()
    for m in members:
        parts = PurePosixPath(m.name).parts
        if m.name.startswith("/") or ".." in parts or not (m.isfile() or m.isdir()):
            raise BackupError(f"refusing archive member {m.name!r}")
        if parts[0] not in (DB_MEMBER, FILES_MEMBER, MANIFEST):
            raise BackupError(f"unexpected archive member {m.name!r}")
    if DB_MEMBER not in {m.name for m in members}:
        raise BackupError("archive has no database")
    return members


def restore(archive: Path, database_url: str, data_dir: Path, files_dir: Path, force: bool = False) -> dict:
    """Put the archive's database and files in place; returns its manifest."""
    db = _sqlite_path(database_url)
    if not archive.is_file():
        raise BackupError(f"{archive}: no such file")
    if data_dir.exists() and any(data_dir.iterdir()) and not force:
        raise BackupError(f"{data_dir} is not empty: restore with --force to replace its contents")
    try:
        with tarfile.open(archive, "r:gz") as tar:
            members = _check_members(tar)
            with tempfile.TemporaryDirectory(dir=data_dir.parent if data_dir.parent.exists() else None) as tmp:
                tar.extractall(tmp, members=members, filter="data")
                manifest = json.loads((Path(tmp) / MANIFEST).read_text()) if (Path(tmp) / MANIFEST).exists() else {}
                for suffix in ("", "-wal", "-shm"):
                    Path(f"{db}{suffix}").unlink(missing_ok=True)
                shutil.rmtree(files_dir, ignore_errors=True)
                db.parent.mkdir(parents=True, exist_ok=True)
                shutil.move(str(Path(tmp) / DB_MEMBER), db)
                if (Path(tmp) / FILES_MEMBER).is_dir():
                    files_dir.parent.mkdir(parents=True, exist_ok=True)
                    shutil.move(str(Path(tmp) / FILES_MEMBER), files_dir)
    except (tarfile.TarError, OSError, json.JSONDecodeError) as exc:
        raise BackupError(f"{archive}: {exc}") from exc
    return manifest
