"""The audit trail: ``record`` adds an append-only AuditEvent in the caller's transaction; ``listing`` reads.

Call ``record`` from a service right before its ``session.commit()`` so the change and its audit row
land together (or not at all). ``before``/``after`` are version ids (or short states) as strings.
Nothing updates or deletes these rows (database triggers refuse both, on SQLite and PostgreSQL), and the
rows form a hash chain: each event's ``sha256`` covers its content and the previous event's hash
(``prev_sha256``), and ``audit_chain`` holds the head, locked by each writer so that events chain in commit
order. :func:`verify_chain` (``groundrisk audit verify``, and a check of the newest events at start) finds a
changed byte, a removed or reordered row, or a cut-off tail.

The chain is keyed (:class:`ChainKey`): each event's hash is an HMAC-SHA256 with a secret kept outside the
database, in ``<data_dir>/signing/`` (:data:`KEY_FILE`, owner-only, made at the first start or first event),
so someone who can write the database but not read that folder cannot re-hash an edited trail. The key file
also says from which event on the chain is keyed and the unkeyed chain's last hash before it (an installation
upgraded from an unkeyed trail): every event from then on must carry a keyed hash, so NULLing the hashes (an
"all legacy" trail) or re-hashing with plain sha256 is found. A cut tail whose head row was moved to match is
found by a signed report, which carries the chain's head (``reports.gather``: ``audit_chain``) and whose
check (``reports.verify_hashes``) looks that event up.

The key reaches :func:`record` and :func:`verify_chain` through the session (``session.info[INFO_KEY]``, set
by the server, the CLI and the Celery workers: :func:`key_sessions`); a session without one, on a SQLite file, finds
the key in the ``signing`` folder beside the database (the data dir's layout).
"""

from __future__ import annotations

import base64
import hashlib
import hmac
import json
import os
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path

from sqlalchemy import func, select
from sqlalchemy.engine import make_url
from sqlalchemy.orm import Session, sessionmaker

from app import models
from app.db import get_row
from app.models import utcnow
from app.services.signing import canonical_json

KEY_FILE = "audit-chain.key"
"""The chain's HMAC key and where the keyed chain begins (JSON), in the data dir's ``signing`` folder."""
INFO_KEY = "audit_chain_key"


@dataclass(frozen=True)
class ChainKey:
    """The audit chain's secret and the event from which every event is HMAC-chained with it."""

    secret: bytes
    keyed_from_id: int  # events with this id and above carry HMAC hashes
    anchor_sha256: str | None  # the (unkeyed) chain's head when the key was made: the first keyed event's link


def load_key(folder: Path, session: Session) -> ChainKey:
    """The chain key in ``folder`` (made on first use, owner-only, from the trail as it then is)."""
    path = folder / KEY_FILE
    if not path.exists():
        head = session.get(models.AuditChain, 1)
        last = session.scalar(select(func.max(models.AuditEvent.id))) or 0
        data = {"secret": base64.b64encode(os.urandom(32)).decode(), "keyed_from_id": last + 1,
                "anchor_sha256": head.head_sha256 if head is not None else None}
        folder.mkdir(parents=True, exist_ok=True, mode=0o700)
        tmp = folder / f".{KEY_FILE}.{os.getpid()}.tmp"
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "w") as f:
            json.dump(data, f)
        try:
            os.link(tmp, path)  # atomic, and never over a key another process made meanwhile
        except FileExistsError:
            pass
        finally:
            tmp.unlink()
    data = json.loads(path.read_text())
    return ChainKey(base64.b64decode(data["secret"]), int(data["keyed_from_id"]), data.get("anchor_sha256"))


def key_sessions(session_factory: sessionmaker[Session], data_dir: Path) -> None:
    """Give every session of ``session_factory`` the chain key of the installation in ``data_dir`` (what
    :func:`record` signs with): the server, the CLI and the Celery workers call it once."""
    with session_factory() as session:
        key = load_key(data_dir / "signing", session)
    session_factory.configure(info={INFO_KEY: key})


def _key(session: Session) -> ChainKey | None:
    key = session.info.get(INFO_KEY)
    if key is None:
        url = make_url(str(session.get_bind().url))
        if url.get_backend_name() == "sqlite" and url.database and url.database != ":memory:":
            key = session.info[INFO_KEY] = load_key(Path(url.database).parent / "signing", session)
    return key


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
    key = _key(session)
    event.sha256 = event_hash(event, key.secret if key is not None else None)
    session.add(event)
    session.flush()
    head.head_id, head.head_sha256 = event.id, event.sha256
    return event


def event_hash(event: models.AuditEvent, secret: bytes | None = None) -> str:
    """HMAC-SHA256 with ``secret`` (plain sha256 for events before the chain was keyed) over the previous event's
    hash and this event's content (not its id)."""
    content = canonical_json([event.prev_sha256, event.at.isoformat(), event.actor, event.action, event.object_type,
                              event.object_id, event.before, event.after, event.detail])
    if secret is None:
        return hashlib.sha256(content).hexdigest()
    return hmac.new(secret, content, hashlib.sha256).hexdigest()


def _broken(rows: list, at: int | None, reason: str) -> dict:
    return {"ok": False, "events": len(rows), "broken_at": at, "reason": reason}


def verify_chain(session: Session, newest: int | None = None) -> dict:
    """Walk the chain (the ``newest`` events only, when given); ``ok`` with counts, or the first break."""
    q = select(models.AuditEvent).order_by(models.AuditEvent.id)
    if newest is not None:
        q = select(models.AuditEvent).order_by(models.AuditEvent.id.desc()).limit(newest)
    rows = list(session.scalars(q))
    rows.sort(key=lambda e: e.id)
    key = _key(session)
    keyed_from = key.keyed_from_id if key is not None else None
    legacy = 0
    prev: str | None = None
    started = False
    for i, event in enumerate(rows):
        keyed = keyed_from is not None and event.id >= keyed_from
        if event.sha256 is None and not started and not keyed:
            legacy += 1  # from before the chain existed
            continue
        if keyed and event.id == keyed_from:
            prev = key.anchor_sha256  # the first keyed event links to the unkeyed chain's head
        elif not started and newest is not None and i == 0:
            prev = event.prev_sha256  # a window starts mid-chain: trust its first link
        started = True
        if event.sha256 is None and keyed:
            return _broken(rows, event.id, "an event without its keyed hash after the keyed chain began (hashes "
                                           "removed)")
        if event.sha256 is None or event.prev_sha256 != prev:
            return _broken(rows, event.id, "a row is missing, reordered or inserted before this one")
        if not hmac.compare_digest(event_hash(event, key.secret if keyed else None), event.sha256):
            return _broken(rows, event.id, "this row was changed (or re-hashed without the chain's key)")
        prev = event.sha256
    if key is not None and newest is None and key.anchor_sha256 is not None and \
            not any(e.id == keyed_from - 1 and e.sha256 == key.anchor_sha256 for e in rows):
        return _broken(rows, keyed_from - 1, "the events before the keyed chain began were removed or changed")
    head = session.get(models.AuditChain, 1)
    if head is not None and head.head_sha256 != prev and (started or head.head_sha256 is not None):
        return _broken(rows, head.head_id, "the newest events were removed (the chain's head names a later one)")
    return {"ok": True, "events": len(rows), "chained": len(rows) - legacy, "legacy": legacy,
            "keyed": sum(1 for e in rows if keyed_from is not None and e.id >= keyed_from)}


def chain_head(session: Session) -> dict:
    """The chain's head (the newest event's id and hash), which a signed report carries as a second record."""
    head = session.get(models.AuditChain, 1)
    return {"head_id": head.head_id if head else None, "head_sha256": head.head_sha256 if head else None}


def head_problem(session: Session, named: object) -> str | None:
    """Why a report's recorded chain head (:func:`chain_head`) no longer matches the trail, else None."""
    if not isinstance(named, dict) or not isinstance(named.get("head_id"), int):
        return None
    event = get_row(session, models.AuditEvent, named["head_id"])
    if event is None or event.sha256 != named.get("head_sha256"):
        return (f"audit event {named['head_id']}, the trail's head when the report was made, is "
                f"{'gone' if event is None else 'changed'}: the audit trail was cut or rewritten")
    return None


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
