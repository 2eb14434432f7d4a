"""Risk table versions: seed the paper's table, create immutable versions, pick the default, diff.

The stored rows stay in this module (CRUD and :func:`public`): whatever draws or reports with a version gets it
as the value :class:`app.risk.tables.RiskTable` (:func:`resolve`, :func:`find`), loaded once where a request or a
job names it and passed down from there."""

from __future__ import annotations

from datetime import datetime

from sqlalchemy import func, select, update
from sqlalchemy.exc import IntegrityError, OperationalError
from sqlalchemy.orm import Session

from app import models
from app.db import get_row
from app.risk import tables
from app.risk.taxonomy import CLASSES
from app.schemas import LevelChange, RiskEntry, RiskTableCreate, RiskTablePublic
from app.services import audit
from app.services.errors import Conflict, Invalid, NotFound


def seed_default(session: Session) -> None:
    """On an empty database, store the paper-default table as version 1 and make it the default."""
    if session.scalar(select(func.count()).select_from(models.RiskTable)):
        return
    t = tables.default_table()
    session.add(models.RiskTable(name=t.name, version=t.version, note=t.note, levels=list(t.levels),
                                 author="groundrisk", is_default=True))
    session.commit()


def get(session: Session, table_id: int) -> models.RiskTable:
    row = session.get(models.RiskTable, table_id)
    if row is None:
        raise NotFound(f"risk table {table_id} not found")
    return row


def default(session: Session) -> models.RiskTable:
    row = session.scalar(select(models.RiskTable).where(models.RiskTable.is_default))
    if row is None:
        raise NotFound("no default risk table")
    return row


def resolve(session: Session, table_id: int | None = None) -> tables.RiskTable:
    """The version ``table_id``, or the default one when None, as a value (NotFound when there is none)."""
    return as_table(default(session) if table_id is None else get(session, table_id))


def find(session: Session, table_id: int) -> tables.RiskTable | None:
    """The version ``table_id`` as a value, None when it is not stored (a report naming a table since removed) or
    ``table_id`` cannot be an id."""
    row = get_row(session, models.RiskTable, table_id)
    return None if row is None else as_table(row)


def as_table(row: models.RiskTable) -> tables.RiskTable:
    """The stored version ``row`` as the value the map engine takes."""
    return tables.RiskTable(name=row.name, version=row.version, levels=tuple(row.levels), note=row.note, id=row.id)


def saved(session: Session, table: tables.RiskTable) -> tuple[str, datetime, bool]:
    """(author, created_at, is_default now) of the stored version ``table``."""
    row = get(session, table.id)
    return row.author, row.created_at, row.is_default


def list_all(session: Session) -> list[models.RiskTable]:
    return list(session.scalars(select(models.RiskTable).order_by(models.RiskTable.name, models.RiskTable.version)))


SAVE_ATTEMPTS = 8
"""Version numbers tried when concurrent saves of one table race for the next number."""


def create_version(session: Session, data: RiskTableCreate, *, actor: str = "system") -> models.RiskTable:
    """Validate the entries and store them as the next version of ``data.name``; the same levels as its latest
    version are refused (Conflict naming that version): a version should record a change."""
    try:
        levels = tables.parse_entries([e.model_dump(exclude_none=True) for e in data.entries])
    except tables.RiskTableError as exc:
        raise Invalid(str(exc)) from exc
    for _ in range(SAVE_ATTEMPTS):
        latest = session.scalar(select(func.max(models.RiskTable.version)).where(models.RiskTable.name == data.name))
        prev_row = session.scalar(select(models.RiskTable).where(models.RiskTable.name == data.name,
                                                                 models.RiskTable.version == latest))
        if prev_row is not None and list(prev_row.levels) == list(levels):
            raise Conflict(f"no change: the levels are those of {data.name} version {prev_row.version} "
                           f"(id {prev_row.id}); change a level to save a new version")
        previous = prev_row.id if prev_row is not None else None
        row = models.RiskTable(name=data.name, version=(latest or 0) + 1, note=data.note, levels=list(levels),
                               author=actor if actor != "system" else data.author)
        session.add(row)
        try:
            session.flush()
        except (IntegrityError, OperationalError):  # a concurrent save took this number (PostgreSQL: unique
            # violation; SQLite: its write lock, or a snapshot gone stale under WAL): number it after that one
            session.rollback()
            continue
        audit.record(session, actor=actor, action="risk_table.create", object_type="risk_table", object_id=row.id,
                     before=previous, after=row.id)
        session.commit()
        return row
    raise Conflict(f"{data.name}: other versions were being saved at the same time; reload and save again")


def set_default(session: Session, table_id: int, *, actor: str = "system") -> models.RiskTable:
    row = get(session, table_id)
    old = session.scalar(select(models.RiskTable.id).where(models.RiskTable.is_default))
    session.execute(update(models.RiskTable).where(models.RiskTable.is_default).values(is_default=False))
    session.flush()
    row.is_default = True
    audit.record(session, actor=actor, action="risk_table.set_default", object_type="risk_table",
                 object_id=row.id, before=old, after=row.id)
    session.commit()
    return row


def _previous(session: Session, row: models.RiskTable) -> models.RiskTable | None:
    return session.scalar(
        select(models.RiskTable)
        .where(models.RiskTable.name == row.name, models.RiskTable.version < row.version)
        .order_by(models.RiskTable.version.desc())
        .limit(1)
    )


def public(session: Session, row: models.RiskTable) -> RiskTablePublic:
    """JSON view of a version, with the diff against the previous version of the same name."""
    prev = _previous(session, row)
    diff = []
    if prev is not None:
        diff = [LevelChange(class_id=c.id, name=c.name, old=a, new=b)
                for c, a, b in zip(CLASSES, prev.levels, row.levels) if a != b]
    entries = [RiskEntry(class_id=c.id, name=c.name, level=lv) for c, lv in zip(CLASSES, row.levels)]
    return RiskTablePublic(id=row.id, name=row.name, version=row.version, note=row.note, author=row.author,
                           created_at=row.created_at, is_default=row.is_default, entries=entries,
                           previous_id=prev.id if prev else None, diff=diff)
