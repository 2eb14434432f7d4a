"""The audit trail: ``record`` adds an append-only AuditEvent in the caller's transaction; ``listing`` reads.

Call ``record`` from a service right before its ``session.commit()`` so the change and its audit row
land together (or not at all). ``before``/``after`` are version ids (or short states) as strings.
Nothing updates or deletes these rows (database triggers refuse both, on SQLite and PostgreSQL), and the
rows form a hash chain: each event's ``sha256`` covers its content and the previous event's hash
(``prev_sha256``), and ``audit_chain`` holds the head, locked by each writer so that events chain in commit
order. :func:`verify_chain` (``groundrisk audit verify``, and a check of the newest events at start) finds a
changed byte, a removed or reordered row, or a cut-off tail.
"""

from __future__ import annotations

import hashlib
from datetime import datetime

from sqlalchemy import select
from sqlalchemy.orm import Session

from app import models
from app.models import utcnow
from app.services.signing import canonical_json


def _text(value: object) -> str | None:
    return None if value is None else str(value)[:200]


def record(session: Session, *, actor: str, action: str, object_type: str, object_id: object,
           before: object = None, after: object = None, detail: dict | None = None) -> models.AuditEvent:
    """Add one event, chained to the previous one (not committed: the calling service commits it with its change;
    the chain's head stays locked until then)."""
    head = session.execute(select(models.AuditChain).where(models.AuditChain.id == 1).with_for_update()).scalar_one()
    event = models.AuditEvent(at=utcnow(), actor=actor, action=action, object_type=object_type,
                              object_id=str(object_id), before=_text(before), after=_text(after), detail=detail,
                              prev_sha256=head.head_sha256)
    event.sha256 = event_hash(event)
    session.add(event)
    session.flush()
    head.head_id, head.head_sha256 = event.id, event.sha256
    return event


def event_hash(event: models.AuditEvent) -> str:
    """sha256 over the previous event's hash and this event's content (not its id)."""
    content = [event.prev_sha256, event.at.isoformat(), event.actor, event.action, event.object_type,
               event.object_id, event.before, event.after, event.detail]
    return hashlib.sha256(canonical_json(content)).hexdigest()


def verify_chain(session: Session, newest: int | None = None) -> dict:
    """Walk the chain (the ``newest`` events only, when given); ``ok`` with counts, or the first break."""
    q = select(models.AuditEvent).order_by(models.AuditEvent.id)
    if newest is not None:
        q = select(models.AuditEvent).order_by(models.AuditEvent.id.desc()).limit(newest)
    rows = list(session.scalars(q))
    rows.sort(key=lambda e: e.id)
    legacy = 0
    prev: str | None = None
    started = False
    for i, event in enumerate(rows):
        if event.sha256 is None and not started:
            legacy += 1  # from before the chain existed
            continue
        if not started and newest is not None and i == 0:
            prev = event.prev_sha256  # a window starts mid-chain: trust its first link
        started = True
        if event.sha256 is None or event.prev_sha256 != prev:
            return {"ok": False, "events": len(rows), "broken_at": event.id,
                    "reason": "a row is missing, reordered or inserted before this one"}
        if event_hash(event) != event.sha256:
            return {"ok": False, "events": len(rows), "broken_at": event.id, "reason": "this row was changed"}
        prev = event.sha256
    head = session.get(models.AuditChain, 1)
    if head is not None and head.head_sha256 != prev and (started or head.head_sha256 is not None):
        return {"ok": False, "events": len(rows), "broken_at": head.head_id,
                "reason": "the newest events were removed (the chain's head names a later one)"}
    return {"ok": True, "events": len(rows), "chained": len(rows) - legacy, "legacy": legacy}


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
