"""First run in the browser (issue 38): while no account exists, /setup makes the first admin, guarded by a one-time
code that the server prints in its log at start (as Jupyter's token), so only whoever reads the log can claim
the installation. The code works once: after the first admin exists (made here, by the CLI or from
GROUNDRISK_ADMIN_PASSWORD) the page is gone (404) and the code is forgotten.

The code lives in this process's memory: a server with several web processes prints one code per process, and
each is good only on its own process."""

from __future__ import annotations

import hmac
import secrets
import threading

from sqlalchemy.orm import Session

from app import models
from app.services import accounts
from app.services.errors import Forbidden, NotFound


class FirstRun:
    """The one-time setup code of this process (None once used, or when accounts existed at start)."""

    def __init__(self, code: str | None):
        self._code = code
        self._lock = threading.Lock()

    @classmethod
    def at_start(cls, session: Session) -> FirstRun:
        """A fresh code when the installation has no account yet, else none."""
        return cls(None if accounts.count_users(session) else secrets.token_urlsafe(12))

    @property
    def code(self) -> str | None:
        return self._code

    def pending(self, session: Session) -> bool:
        """Whether /setup is open: a code is held and still no account exists."""
        if self._code is not None and accounts.count_users(session):
            self._code = None  # an admin was made another way (the CLI): the page is gone
        return self._code is not None

    def create_admin(self, session: Session, *, code: str, username: str, password: str) -> models.User:
        """The first admin, if ``code`` is this process's one-time code and no account exists yet; the code is
        then spent. 404 once set up, 403 for a wrong code, 422 for a bad name or password (the code stays)."""
        with self._lock:  # two browsers racing: one admin
            if not self.pending(session):
                raise NotFound("this installation is set up already: log in")
            if not hmac.compare_digest(code.strip().encode(), self._code.encode()):
                raise Forbidden("wrong setup code: copy it from the server's log (the line 'first run: ...')")
            user = accounts.create_user(session, username=username, role="admin", password=password,
                                        actor="first-run setup")
            self._code = None
            return user
