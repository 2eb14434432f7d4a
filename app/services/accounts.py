"""Accounts: users (argon2 password hashes), API tokens and browser sessions (only sha256 of secrets stored).

Secrets are 32 random bytes (``secrets.token_urlsafe``); a token looks like ``grk_<...>``. Lookups hash
the presented secret and compare by index, so timing reveals nothing useful.
"""

from __future__ import annotations

import hashlib
import re
import secrets
from datetime import timedelta

from argon2 import PasswordHasher
from argon2.exceptions import InvalidHashError, VerificationError
from sqlalchemy import delete, func, select
from sqlalchemy.orm import Session

from app import models
from app.models import utcnow
from app.policy import ROLES
from app.services import audit
from app.services.errors import Conflict, Invalid

TOKEN_PREFIX = "grk_"
USERNAME = re.compile(r"^[A-Za-z0-9_.-]{1,64}$")
MIN_PASSWORD = 8
_hasher = PasswordHasher()
_DUMMY_HASH = _hasher.hash("not a real password")


def sha256(secret: str) -> str:
    return hashlib.sha256(secret.encode()).hexdigest()


def count_users(session: Session) -> int:
    return session.scalar(select(func.count()).select_from(models.User)) or 0


def create_user(session: Session, *, username: str, role: str, password: str, actor: str = "cli") -> models.User:
    """A new account; refuses a bad name, unknown role, short password or taken name."""
    if not USERNAME.match(username or ""):
        raise Invalid("username: 1-64 characters of letters, digits, '_', '.', '-'")
    if role not in ROLES:
        raise Invalid(f"role: must be one of {', '.join(ROLES)}")
    if len(password or "") < MIN_PASSWORD:
        raise Invalid(f"password: at least {MIN_PASSWORD} characters")
    if session.scalar(select(models.User).where(models.User.username == username)):
        raise Conflict(f"user {username!r} already exists")
    user = models.User(username=username, role=role, password_hash=_hasher.hash(password))
    session.add(user)
    session.flush()
    audit.record(session, actor=actor, action="user.create", object_type="user", object_id=user.id, after=role)
    session.commit()
    return user


def list_users(session: Session) -> list[models.User]:
    return list(session.scalars(select(models.User).order_by(models.User.id)))


def authenticate(session: Session, username: str, password: str) -> models.User | None:
    """The enabled user with that password, else None (same work either way)."""
    user = session.scalar(select(models.User).where(models.User.username == username))
    try:
        _hasher.verify(user.password_hash if user else _DUMMY_HASH, password)
    except (VerificationError, InvalidHashError):
        return None
    if user is None or user.disabled:
        return None
    if _hasher.check_needs_rehash(user.password_hash):
        user.password_hash = _hasher.hash(password)
        session.commit()
    return user


def create_token(session: Session, *, user: models.User, name: str = "", actor: str | None = None) -> str:
    """A new bearer token for ``user``; returns the secret (shown once; only its hash is stored)."""
    secret = TOKEN_PREFIX + secrets.token_urlsafe(32)
    row = models.ApiToken(user_id=user.id, name=name[:100], token_sha256=sha256(secret))
    session.add(row)
    session.flush()
    audit.record(session, actor=actor or user.username, action="token.create", object_type="api_token",
                 object_id=row.id, after=user.username)
    session.commit()
    return secret


def user_for_token(session: Session, secret: str) -> models.User | None:
    row = session.scalar(select(models.ApiToken).where(models.ApiToken.token_sha256 == sha256(secret),
                                                       models.ApiToken.revoked_at.is_(None)))
    return row.user if row is not None and not row.user.disabled else None


def get_user(session: Session, username: str) -> models.User | None:
    return session.scalar(select(models.User).where(models.User.username == username))


def start_session(session: Session, *, user: models.User, hours: float) -> tuple[str, str]:
    """Log ``user`` in: returns (cookie secret, CSRF token); expired sessions are swept."""
    now = utcnow()
    session.execute(delete(models.UserSession).where(models.UserSession.expires_at < now))
    secret, csrf = secrets.token_urlsafe(32), secrets.token_urlsafe(32)
    session.add(models.UserSession(user_id=user.id, token_sha256=sha256(secret), csrf_token=csrf,
                                   expires_at=now + timedelta(hours=hours)))
    audit.record(session, actor=user.username, action="session.login", object_type="user", object_id=user.id)
    session.commit()
    return secret, csrf


def find_session(session: Session, secret: str) -> models.UserSession | None:
    row = session.scalar(select(models.UserSession).where(models.UserSession.token_sha256 == sha256(secret)))
    if row is None or row.expires_at < utcnow() or row.user.disabled:
        return None
    return row


def end_session(session: Session, secret: str) -> None:
    row = session.scalar(select(models.UserSession).where(models.UserSession.token_sha256 == sha256(secret)))
    if row is not None:
        audit.record(session, actor=row.user.username, action="session.logout", object_type="user",
                     object_id=row.user_id)
        session.delete(row)
        session.commit()
