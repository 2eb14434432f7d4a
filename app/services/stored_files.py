"""Which stored files the database names, and the sweep of those it does not (left by a crash between a
file's write and its row's commit).

:data:`FILE_REFERENCES` is the one list of (table, column, storage kinds) holding a stored file's sha256;
:func:`referenced` reads them through any ``execute(sql) -> rows`` (a SQLAlchemy session, or sqlite3 for
backups). Previews (``<image sha>_<size>``) and an orthomosaic's COGs (``<image sha>_<layer>``) belong to their
image. Superpixel files are a cache keyed by other names and are left alone.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Iterable

from sqlalchemy import text
from sqlalchemy.orm import Session

from app.storage import Storage

log = logging.getLogger(__name__)

FILE_REFERENCES = (
    ("media", "sha256", ("image", "video", "work")),
    ("prediction", "mask_sha256", ("mask",)),
    ("prediction", "confidence_sha256", ("confidence",)),
    ("prediction", "probs_sha256", ("probs",)),
    ("frame", "remembered_sha256", ("mask",)),
    ("label", "mask_sha256", ("mask",)),
)
"""(table, column, storage kinds): every stored file a row names, by its sha256 (``app.storage`` layout)."""
SWEPT_KINDS = ("image", "video", "work", "mask", "confidence", "probs", "preview", "ortho")
OWNED_KINDS = ("preview", "ortho")
"""Kinds named ``<image sha>_<what>``: they belong to their image (previews; an orthomosaic's COGs)."""
ORPHAN_GRACE_S = 3600.0
"""A file younger than this is never swept: its row may be about to commit in another process."""


def referenced(execute: Callable[[str], Iterable[tuple]]) -> list[tuple[str, str, tuple[str, ...], str]]:
    """(table, column, kinds, sha) of every file reference in the database."""
    return [(table, column, kinds, sha)
            for table, column, kinds in FILE_REFERENCES
            for (sha,) in execute(f"SELECT DISTINCT {column} FROM {table} WHERE {column} IS NOT NULL")]


def sweep_orphans(session: Session, storage: Storage, older_than_s: float = ORPHAN_GRACE_S) -> int:
    """Delete stored files no row names whose last write is ``older_than_s`` ago; returns the count."""
    names = {sha for *_, sha in referenced(lambda sql: session.execute(text(sql)).all())}
    cutoff, swept = time.time() - older_than_s, 0
    for kind in SWEPT_KINDS:
        for path in (storage.root / kind).rglob("*") if (storage.root / kind).is_dir() else ():
            if not path.is_file() or path.name.startswith("."):
                continue
            name = path.name.split(".", 1)[0]
            if (name.rsplit("_", 1)[0] if kind in OWNED_KINDS else name) in names:
                continue
            try:
                if path.stat().st_mtime <= cutoff:
                    path.unlink()
                    swept += 1
            except FileNotFoundError:
                pass
    if swept:
        log.warning("removed %d stored file(s) that no database row names (left by an interrupted upload)", swept)
    return swept
