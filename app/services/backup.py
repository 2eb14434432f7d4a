"""Backup and restore of one installation: the SQLite database (online backup API, consistent while the
server runs), the files dir, the model versions kept in the data dir (retrained models: ONNX + card) and the
installation's keys (``signing/``: the report-signing Ed25519 key and the audit chain's HMAC key, so reports
signed before a restore still verify and the trail stays checkable), in one ``.tar.gz`` with a manifest. The
archive is a secret (password hashes, the private keys): it is written owner-only; keep it so. A PostgreSQL
installation is refused with a message pointing to ``pg_dump``.

Restore refuses a non-empty data dir unless ``force``; archive members are checked (no absolute paths,
no '..', no links) before anything is written. Model versions that lived in the backed-up data dir are
re-pointed at the restored data dir, and the restore ends with a check that every file the database
names (media, predictions, frames, labels, model versions) is present: :func:`missing_files`.
"""

from __future__ import annotations

import io
import json
import shutil
import sqlite3
import tarfile
import tempfile
import time
from contextlib import closing
from pathlib import Path, PurePosixPath

from sqlalchemy.engine import make_url

from app.db import owner_only
from app.errors import DomainError
from app.ml.model_card import card_path_for
from app.services.stored_files import referenced

DB_MEMBER = "groundrisk.sqlite3"
FILES_MEMBER = "files"
MODELS_MEMBER = "models"
SIGNING_MEMBER = "signing"
MANIFEST = "manifest.json"


class BackupError(DomainError):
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
        data_dir = files_dir.parent.resolve()
        models = _model_files(copy, data_dir)
        keys = sorted(p for p in (data_dir / SIGNING_MEMBER).glob("*") if p.is_file() and not p.name.startswith("."))
        manifest = {"created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "files": len(files),
                    "models": len(models), "bytes": sum(p.stat().st_size for p in files + models),
                    "data_dir": str(data_dir), "keys": [p.name for p in keys]}
        partial = out.with_name(out.name + ".partial")
        partial.touch(mode=0o600)  # the archive holds password hashes and every file: owner only
        partial.chmod(0o600)
        with tarfile.open(partial, "w:gz") as tar:
            data = json.dumps(manifest).encode()
            info = tarfile.TarInfo(MANIFEST)
            info.size = len(data)
            tar.addfile(info, io.BytesIO(data))
            tar.add(copy, DB_MEMBER)
            for p in files:
                tar.add(p, f"{FILES_MEMBER}/{p.relative_to(files_dir).as_posix()}")
            for p in models:
                tar.add(p, f"{MODELS_MEMBER}/{p.relative_to(data_dir / MODELS_MEMBER).as_posix()}")
            for p in keys:
                tar.add(p, f"{SIGNING_MEMBER}/{p.name}")
        partial.replace(out)
    return manifest


def _check_members(tar: tarfile.TarFile) -> list[tarfile.TarInfo]:
    members = tar.getmembers()
    for m in members:
        parts = PurePosixPath(m.name).parts
        if m.name.startswith("/") or ".." in parts or not (m.isfile() or m.isdir()):
            raise BackupError(f"refusing archive member {m.name!r}")
        if parts[0] not in (DB_MEMBER, FILES_MEMBER, MODELS_MEMBER, SIGNING_MEMBER, MANIFEST):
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
                if (Path(tmp) / MODELS_MEMBER).is_dir():
                    shutil.rmtree(data_dir / MODELS_MEMBER, ignore_errors=True)
                    data_dir.mkdir(parents=True, exist_ok=True)
                    shutil.move(str(Path(tmp) / MODELS_MEMBER), data_dir / MODELS_MEMBER)
                if (Path(tmp) / SIGNING_MEMBER).is_dir():
                    _restore_keys(Path(tmp) / SIGNING_MEMBER, data_dir / SIGNING_MEMBER)
                owner_only(database_url)  # at once, not from the server's next start
        if manifest.get("data_dir"):
            _repoint_models(db, Path(manifest["data_dir"]), data_dir.resolve())
    except (tarfile.TarError, OSError, json.JSONDecodeError, sqlite3.Error) as exc:
        raise BackupError(f"{archive}: {exc}") from exc
    manifest["missing"] = missing_files(db, files_dir)
    return manifest


def _restore_keys(src: Path, dest: Path) -> None:
    """The archive's keys in place of the data dir's (owner-only: the folder 0700, each key 0600)."""
    shutil.rmtree(dest, ignore_errors=True)
    dest.parent.mkdir(parents=True, exist_ok=True)
    shutil.move(str(src), dest)
    dest.chmod(0o700)
    for key in dest.iterdir():
        key.chmod(0o600)


def _model_files(db: Path, data_dir: Path) -> list[Path]:
    """The ONNX files and cards of the model versions stored under ``data_dir/models``."""
    out = []
    with closing(sqlite3.connect(db)) as conn:
        for (path,) in _rows(conn, "SELECT path FROM model_version"):
            onnx = Path(path)
            if onnx.is_relative_to(data_dir / MODELS_MEMBER):
                out += [p for p in (onnx, card_path_for(onnx)) if p.is_file()]
    return sorted(set(out))


def _repoint_models(db: Path, old: Path, new: Path) -> None:
    """Model versions that lived in the backed-up data dir now live in the restored one."""
    if old == new:
        return
    with closing(sqlite3.connect(db)) as conn, conn:
        for row_id, path in _rows(conn, "SELECT id, path FROM model_version"):
            if Path(path).is_relative_to(old / MODELS_MEMBER):
                conn.execute("UPDATE model_version SET path = ? WHERE id = ?",
                             (str(new / Path(path).relative_to(old)), row_id))


def missing_files(db: Path, files_dir: Path) -> list[str]:
    """Every file the database names that is not there (``table.column = sha`` or a model path); [] when whole."""
    missing = []
    with closing(sqlite3.connect(db)) as conn:
        for table, column, kinds, sha in referenced(lambda sql: _rows(conn, sql)):
            if not any(next((files_dir / kind / sha[:2]).glob(f"{sha}.*"), None) for kind in kinds):
                missing.append(f"{table}.{column} = {sha}")
        for (path,) in _rows(conn, "SELECT path FROM model_version"):
            if not Path(path).is_file():
                missing.append(f"model_version.path = {path}")
    return missing


def _rows(conn: sqlite3.Connection, sql: str, params: tuple = ()) -> list[tuple]:
    """The rows of ``sql``, or none when its table does not exist (a database from before that table)."""
    try:
        return conn.execute(sql, params).fetchall()
    except sqlite3.OperationalError as exc:
        if "no such table" in str(exc):
            return []
        raise
