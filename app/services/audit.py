"""The audit trail: ``record`` adds an append-only AuditEvent in the caller's transaction; ``listing`` reads.

Call ``record`` from a service right before its ``session.commit()`` so the change and its audit row
land together (or not at all). ``before``/``after`` are version ids (or short states) as strings.
Nothing updates or deletes these rows (database triggers refuse both, on SQLite and PostgreSQL).
"""

from __future__ import annotations

from datetime import datetime

from sqlalchemy import select
from sqlalchemy.orm import Session

from app import models


def _text(value: object) -> str | None:
    return None if value is None else str(value)[:200]


def record(session: Session, *, actor: str, action: str, object_type: str, object_id: object,
           before: object = None, after: object = None, detail: dict | None = None) -> models.AuditEvent:
    """Add one event (not committed: the calling service commits it with its change)."""
    event = models.AuditEvent(actor=actor, action=action, object_type=object_type, object_id=str(object_id),
                              before=_text(before), after=_text(after), detail=detail)
    session.add(event)
    return event


def listing(session: Session, *, actor: str | None = None, object_type: str | None = None,
            object_id: str | None = None, since: datetime | None = None, limit: int = 200,
            before_id: int | None = None) -> list[models.AuditEvent]:
    """Newest first, filtered; page with ``before_id`` (the smallest id of the previous page)."""
    q = select(models.AuditEvent).order_by(models.AuditEvent.id.desc()).limit(limit)
    if actor:
        q = q.where(models.AuditEvent.actor == actor)
    if object_type:
        q = q.where(models.AuditEvent.object_type == object_type)
    if object_id:
        q = q.where(models.AuditEvent.object_id == object_id)
    if since:
        q = q.where(models.AuditEvent.at >= since)
    if before_id:
        q = q.where(models.AuditEvent.id < before_id)
    return list(session.scalars(q))
