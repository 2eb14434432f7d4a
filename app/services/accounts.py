"""Accounts: users (argon2 password hashes, disable/enable), API tokens (expiring, listable, revocable) and
browser sessions (only sha256 of secrets stored).

Password hashing (argon2: tens of milliseconds of CPU and 64 MiB each) goes through :func:`hash_password` and
:func:`check_password`, which let at most :data:`HASH_CONCURRENCY` hashes run at once in the process
(:data:`HASHING`); a caller that waits longer than :data:`HASH_WAIT_S` for its turn gets ``limits.Busy`` (503
with Retry-After).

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
from sqlalchemy import delete, func, select, update
from sqlalchemy.orm import Session

from app import models
from app.models import utcnow
from app.policy import ROLES
from app.schemas import TokenPublic
from app.services import audit
from app.services.errors import Conflict, Forbidden, Invalid, NotFound
from app.services.limits import Gate

TOKEN_PREFIX = "grk_"
USERNAME = re.compile(r"^[A-Za-z0-9_.-]{1,64}$")
MIN_PASSWORD = 8
HASH_CONCURRENCY = 2
"""Password hashes running at once in this process (each takes a core and 64 MiB)."""
HASH_WAIT_S = 10.0
"""How long a login waits for a hashing slot before it is refused with ``limits.Busy``."""
_hasher = PasswordHasher()
HASHING = Gate("checking passwords", HASH_CONCURRENCY, HASH_WAIT_S)


def hash_password(password: str) -> str:
    with HASHING.slot():
        return _hasher.hash(password)


def check_password(password_hash: str, password: str) -> bool:
    """Whether ``password`` matches ``password_hash`` (False for a malformed hash)."""

    with HASHING.slot():
        try:
            return _hasher.verify(password_hash, password)
        except (VerificationError, InvalidHashError):
            return False


_DUMMY_HASH = _hasher.hash("not a real password")


def sha256(secret: str) -> str:
    return hashlib.sha256(secret.encode()).hexdigest()


def count_users(session: Session) -> int:
    return session.scalar(select(func.count()).select_from(models.User)) or 0


COMMON_PASSWORDS = frozenset("""password password1 password12 password123 passw0rd p@ssw0rd 12345678 123456789
1234567890 87654321 11111111 00000000 qwertyui qwertyuiop qwerty123 azertyui asdfghjk 1q2w3e4r 1qaz2wsx abcdefgh
abcd1234 iloveyou sunshine princess football baseball superman trustno1 letmein1 welcome1 admin123 administrator
changeme changeme1 groundrisk""".split())
"""Passwords refused whatever their length (the most common ones of eight characters and more, and this app's name)."""


def password_problem(password: str, username: str = "") -> str | None:
    """Why ``password`` is too weak (short, common, all digits or one character, the username), else None."""
    if len(password or "") < MIN_PASSWORD:
        return f"password: at least {MIN_PASSWORD} characters"
    if password.lower() in COMMON_PASSWORDS or password.isdigit() or len(set(password)) < 3:
        return "password: too common or too simple (all digits, one or two characters, or a well-known password)"
    if username and password.lower() == username.lower():
        return "password: must not be the username"
    return None


def create_user(session: Session, *, username: str, role: str, password: str, actor: str = "cli") -> models.User:
    """A new account; refuses a bad name, unknown role, weak password or taken name (taken whatever its case:
    'ADMIN' beside 'admin' would share its login throttle and fool a reader of the audit trail)."""
    if not USERNAME.match(username or ""):
        raise Invalid("username: 1-64 characters of letters, digits, '_', '.', '-'")
    if role not in ROLES:
        raise Invalid(f"role: must be one of {', '.join(ROLES)}")
    if problem := password_problem(password, username):
        raise Invalid(problem)
    taken = session.scalar(select(models.User.username).where(func.lower(models.User.username) == username.lower()))
    if taken:
        raise Conflict(f"user {taken!r} already exists" + (f" (names differ only by case: {username!r})"
                                                             if taken != username else ""))
    user = models.User(username=username, role=role, password_hash=hash_password(password))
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
    if not check_password(user.password_hash if user else _DUMMY_HASH, password):
        return None
    if user is None or user.disabled:
        return None
    if _hasher.check_needs_rehash(user.password_hash):
        user.password_hash = hash_password(password)
        session.commit()
    return user


TOKEN_DAYS = 90
"""Default lifetime of a new API token; at most ``MAX_TOKEN_DAYS``."""
MAX_TOKEN_DAYS = 365


def create_token(session: Session, *, user: models.User, name: str = "", days: int = TOKEN_DAYS,
                 actor: str | None = None, from_session: models.UserSession | None = None,
                 from_token: models.ApiToken | None = None) -> str:
    """A new bearer token for ``user`` that expires after ``days`` (and, when made from a browser session,
    no later than that session and at its logout; when made with another token, no later than that token and
    when it is revoked); returns the secret (shown once; only its hash is stored)."""
    if not 1 <= days <= MAX_TOKEN_DAYS:
        raise Invalid(f"expires_days: 1 to {MAX_TOKEN_DAYS}")
    if from_token is not None and user.role != "admin":
        raise Forbidden("a token cannot make tokens: make one from a browser session (log in), or ask an admin")
    expires = utcnow() + timedelta(days=days)
    for parent in (from_session, from_token):
        if parent is not None and parent.expires_at is not None:
            expires = min(expires, parent.expires_at)
    secret = TOKEN_PREFIX + secrets.token_urlsafe(32)
    row = models.ApiToken(user_id=user.id, name=name[:100], token_sha256=sha256(secret), expires_at=expires,
                          session_id=from_session.id if from_session is not None else None,
                          parent_id=from_token.id if from_token is not None else None)
    session.add(row)
    session.flush()
    detail = {"expires_at": expires.isoformat(timespec="seconds"), "from_session": from_session is not None}
    if from_token is not None:
        detail["from_token"] = from_token.id
    audit.record(session, actor=actor or user.username, action="token.create", object_type="api_token",
                 object_id=row.id, after=user.username, detail=detail)
    session.commit()
    return secret


def active_token(session: Session, secret: str) -> models.ApiToken | None:
    """The token with that secret while it works (not revoked or expired, its user enabled), else None."""
    row = token_for_secret(session, secret)
    return row if row is not None and row.active(utcnow()) and not row.user.disabled else None


def _revoke_children(session: Session, parent_ids: list[int]) -> int:
    """Revoke the tokens made with tokens ``parent_ids``, and theirs in turn; returns how many."""
    revoked, now = 0, utcnow()
    while parent_ids:
        children = list(session.scalars(select(models.ApiToken.id).where(models.ApiToken.parent_id.in_(parent_ids))))
        revoked += session.execute(update(models.ApiToken).where(
            models.ApiToken.id.in_(children), models.ApiToken.revoked_at.is_(None)).values(revoked_at=now)).rowcount
        parent_ids = children
    return revoked


def list_tokens(session: Session, user: models.User | None = None) -> list[models.ApiToken]:
    """``user``'s tokens (None: everyone's), newest first, revoked and expired ones included."""
    query = select(models.ApiToken).order_by(models.ApiToken.id.desc())
    if user is not None:
        query = query.where(models.ApiToken.user_id == user.id)
    return list(session.scalars(query))


def public_token(row: models.ApiToken) -> TokenPublic:
    return TokenPublic(id=row.id, name=row.name, username=row.user.username, created_at=row.created_at,
                       expires_at=row.expires_at, revoked_at=row.revoked_at, from_session=row.session_id is not None,
                       active=row.active(utcnow()))


def revoke_token(session: Session, token_id: int, *, by: models.User | None) -> models.ApiToken:
    """Revoke a token of ``by`` (an admin, or the operator's CLI when None: anyone's); someone else's token is
    NotFound, as if absent."""
    row = session.get(models.ApiToken, token_id)
    if row is None or (by is not None and row.user_id != by.id and by.role != "admin"):
        raise NotFound(f"no token {token_id}")
    if row.revoked_at is None:
        row.revoked_at = utcnow()
        children = _revoke_children(session, [row.id])
        audit.record(session, actor=by.username if by else "cli", action="token.revoke", object_type="api_token",
                     object_id=row.id, after=row.user.username, detail={"children_revoked": children} if children
                     else None)
        session.commit()
    return row


def set_disabled(session: Session, user: models.User, disabled: bool, *, actor: str) -> models.User:
    """Disable (ending its sessions and revoking its tokens) or enable an account; the last enabled admin
    cannot be disabled."""
    if disabled and user.role == "admin" and not user.disabled:
        admins = session.scalar(select(func.count()).select_from(models.User).where(
            models.User.role == "admin", models.User.disabled.is_(False))) or 0
        if admins <= 1:
            raise Conflict("the last enabled admin cannot be disabled")
    if user.disabled == disabled:
        return user
    user.disabled = disabled
    if disabled:
        ended = session.execute(delete(models.UserSession).where(models.UserSession.user_id == user.id)).rowcount
        revoked = session.execute(update(models.ApiToken).where(
            models.ApiToken.user_id == user.id, models.ApiToken.revoked_at.is_(None)).values(revoked_at=utcnow())
        ).rowcount
        detail = {"sessions_ended": ended, "tokens_revoked": revoked}
    else:
        detail = None
    audit.record(session, actor=actor, action="user.disable" if disabled else "user.enable", object_type="user",
                 object_id=user.id, after=user.username, detail=detail)
    session.commit()
    return user


def get_user(session: Session, username: str) -> models.User | None:
    return session.scalar(select(models.User).where(models.User.username == username))


def get_user_by_id(session: Session, user_id: int) -> models.User:
    user = session.get(models.User, user_id)
    if user is None:
        raise NotFound(f"no user {user_id}")
    return user


def token_for_secret(session: Session, secret: str) -> models.ApiToken | None:
    return session.scalar(select(models.ApiToken).where(models.ApiToken.token_sha256 == sha256(secret)))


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
        made = list(session.scalars(select(models.ApiToken.id).where(models.ApiToken.session_id == row.id)))
        revoked = session.execute(update(models.ApiToken).where(
            models.ApiToken.session_id == row.id, models.ApiToken.revoked_at.is_(None)).values(revoked_at=utcnow())
        ).rowcount + _revoke_children(session, made)
        audit.record(session, actor=row.user.username, action="session.logout", object_type="user",
                     object_id=row.user_id, detail={"tokens_revoked": revoked} if revoked else None)
        session.delete(row)
        session.commit()
