"""Audit of refused attempts (401/403 requests, failed and throttled logins), aggregated so that a flood
cannot fill the append-only audit trail.

Attempts are grouped by (action, client address, actor) per window of ``window_s`` seconds. The first
attempt of a group writes its audit row at once; further attempts in the same window are only counted, and
when the window closes (noticed at the next attempt of any group, or at :meth:`DenialLog.flush` on shutdown)
one summary row carries their count, time span and the routes or claimed names involved. So a client costs
at most two rows per window however fast it tries.

The actor is the authenticated username, or ``anonymous``; a name the caller merely claimed (a failed
login's username) is a field of the row's ``detail``, never its actor. Counts are per process: several
server processes each write their own summary.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from datetime import datetime, timedelta

from sqlalchemy.orm import Session, sessionmaker

from app.models import utcnow
from app.services import audit

ANONYMOUS = "anonymous"
MAX_GROUPS = 10_000
"""Open groups kept in memory; past this the oldest are closed early (their summaries written)."""
MAX_LISTED = 10
"""Distinct routes / claimed names listed in a summary (their total count is given too)."""


@dataclass
class _Group:
    first_at: datetime
    started: float  # monotonic
    count: int = 0  # attempts after the first (the first has its own row)
    last_at: datetime | None = None
    statuses: dict[str, int] = field(default_factory=dict)
    subjects: dict[str, int] = field(default_factory=dict)  # route templates or claimed names


class DenialLog:
    """Thread-safe aggregator writing audit rows through ``session_factory`` (see the module docstring)."""

    def __init__(self, session_factory: sessionmaker[Session], window_s: float = 60.0):
        self.session_factory, self.window_s = session_factory, window_s
        self._groups: dict[tuple[str, str, str], _Group] = {}
        self._lock = threading.Lock()

    def note(self, *, action: str, address: str, actor: str | None, subject: str, status: int,
             detail: dict | None = None) -> None:
        """One refused attempt: ``subject`` is the route template (requests) or the claimed name (logins)."""
        key = (action, address[:64], (actor or ANONYMOUS)[:64])
        now, at = time.monotonic(), utcnow()
        with self._lock:
            closed = self._close_expired(now)
            group = self._groups.get(key)
            if group is not None:
                group.count += 1
                group.last_at = at
                group.statuses[str(status)] = group.statuses.get(str(status), 0) + 1
                group.subjects[subject] = group.subjects.get(subject, 0) + 1
            else:
                self._groups[key] = _Group(at, now)
                if len(self._groups) > MAX_GROUPS:
                    oldest = min(self._groups, key=lambda k: self._groups[k].started)
                    closed.append((oldest, self._groups.pop(oldest)))
        rows = [self._summary(k, g) for k, g in closed if g.count]
        if group is None:
            rows.append((key, {"status": status, "subject": subject, "window_s": self.window_s, **(detail or {})}))
        self._write(rows)

    def flush(self) -> None:
        """Close every open window now (shutdown), writing the summaries."""
        with self._lock:
            closed, self._groups = list(self._groups.items()), {}
        self._write([self._summary(k, g) for k, g in closed if g.count])

    def _close_expired(self, now: float) -> list[tuple[tuple[str, str, str], _Group]]:
        expired = [k for k, g in self._groups.items() if now - g.started >= self.window_s]
        return [(k, self._groups.pop(k)) for k in expired]

    def _summary(self, key, group: _Group) -> tuple[tuple[str, str, str], dict]:
        subjects = sorted(group.subjects, key=group.subjects.get, reverse=True)
        return key, {"aggregated": True, "count": group.count, "since": _iso(group.first_at),
                     "until": _iso(group.last_at or group.first_at), "statuses": group.statuses,
                     "subjects": subjects[:MAX_LISTED], "distinct_subjects": len(subjects),
                     "window_s": self.window_s}

    def _write(self, rows: list[tuple[tuple[str, str, str], dict]]) -> None:
        if not rows:
            return
        with self.session_factory() as session:
            for (action, address, actor), detail in rows:
                audit.record(session, actor=actor, action=action, object_type="client", object_id=address,
                             detail=detail)
            session.commit()


def _iso(at: datetime) -> str:
    return (at - timedelta(microseconds=at.microsecond)).isoformat()
