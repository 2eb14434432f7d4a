"""Password login with throttling: after ``max_failures`` failed logins for one username (case-insensitive)
from one client address within ``window_s`` seconds, further attempts for that pair are refused
(:class:`Throttled`, HTTP 429 with Retry-After) without checking the password, until the oldest of those
failures leaves the window; a successful login clears that username's failures.

The failures live in a small table (``login_failures``, migration 0008) rather than in memory, so every
process serving the same database (several ``groundrisk serve`` workers, a restart) sees the same counts;
rows older than the window are swept on each attempt. Counting per (username, address) pair means a guesser
cannot lock a user out from elsewhere. Two simultaneous attempts may both pass the check, so a burst can
overshoot ``max_failures`` by the number of concurrent requests.

The password check (argon2: tens of milliseconds and 64 MiB) runs with no write transaction open: the count is
read first and the attempt recorded in one short write after the check, so a login flood never holds SQLite's
write lock through a hash (it starved the job workers and other users' writes into "database is locked");
``accounts`` bounds how many hashes run at once.

Failed and throttled attempts are audited through :class:`app.services.denials.DenialLog`
(``session.login_failed`` / ``session.login_throttled``: actor ``anonymous``, the address as object, the
claimed name in the detail, floods aggregated per window; never the password).
"""

from __future__ import annotations

import math
from datetime import timedelta

from sqlalchemy import delete, select
from sqlalchemy.orm import Session

from app import models
from app.models import utcnow
from app.services import accounts
from app.services.denials import DenialLog
from app.services.errors import ServiceError


class Throttled(ServiceError):
    """Too many recent failures for this username and address; ``retry_after`` in whole seconds."""

    status_code = 429

    def __init__(self, retry_after: int):
        super().__init__(f"Too many failed logins: try again in {retry_after} s.", retry_after=retry_after)
        self.retry_after = retry_after


def log_in(session: Session, username: str, password: str, address: str, *, max_failures: int,
           window_s: float, denials: DenialLog) -> models.User | None:
    """The user for a correct password, None for a wrong one; raises :class:`Throttled` while locked out.
    Failed and throttled attempts go to ``denials`` (aggregated audit, actor ``anonymous``)."""
    now, key, address = utcnow(), username.lower(), address[:64]
    window = timedelta(seconds=window_s)
    failure = models.LoginFailure
    recent = list(session.scalars(select(failure.at).where(failure.username == key, failure.address == address,
                                                           failure.at >= now - window)
                                  .order_by(failure.at.desc()).limit(max_failures)))
    session.rollback()  # reads only so far: nothing of the database is held through the hash below
    if len(recent) >= max_failures:
        retry_after = max(1, math.ceil((recent[-1] + window - now).total_seconds()))
        denials.note(action="session.login_throttled", address=address, actor=None, subject=username[:64],
                     status=429, detail={"claimed": username[:64]})
        raise Throttled(retry_after)
    user = accounts.authenticate(session, username, password)
    session.execute(delete(failure).where(failure.at < now - window))  # one short write, after the hash
    if user is None:
        session.add(failure(username=key, address=address, at=now))
    else:
        session.execute(delete(failure).where(failure.username == key))
    session.commit()
    if user is None:
        denials.note(action="session.login_failed", address=address, actor=None, subject=username[:64], status=401,
                     detail={"claimed": username[:64]})
    return user
