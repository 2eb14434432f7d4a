"""Login/logout pages, the caller (/api/me), API tokens for oneself, and user admin (/api/users)."""

from __future__ import annotations

from typing import Annotated
from urllib.parse import urlsplit

from fastapi import APIRouter, Form, HTTPException, Request, Response, status
from fastapi.responses import HTMLResponse, RedirectResponse
from sqlalchemy.orm import Session

from app import models
from app.deps import CurrentUser, SessionDep, StateDep
from app.schemas import TokenCreate, TokenCreated, TokenPublic, UserCreate, UserPublic
from app.security import SESSION_COOKIE
from app.services import accounts, limits, logins

router = APIRouter(tags=["accounts"])


def _safe_next(target: str | None) -> str:
    """Only same-site paths: '/x', never '//host' or '/\\host' or a scheme."""
    if not target or not target.startswith("/") or target.startswith(("//", "/\\")):
        return "/"
    return target


def _cross_site(request: Request) -> bool:
    """A login POSTed by another site's page (login CSRF: it would log the victim's browser into the attacker's
    account). Browsers name the sending page's origin (``Origin``; ``Sec-Fetch-Site``); scripts send neither."""
    fetch_site = request.headers.get("sec-fetch-site")
    if fetch_site is not None:  # every current browser sends it; it survives proxies that rewrite Host
        return fetch_site not in ("same-origin", "none")
    origin = request.headers.get("origin")
    if origin is None:
        return False
    return origin == "null" or urlsplit(origin).netloc != request.headers.get("host", "")


def _login_page(request: Request, next_: str, error: str = "", code: int = 200) -> HTMLResponse:
    return request.app.state.templates.TemplateResponse(
        request, "login.html", {"next": _safe_next(next_), "error": error}, status_code=code)


@router.get("/login", response_class=HTMLResponse, include_in_schema=False)
def login_page(request: Request, state: StateDep, session: SessionDep, next: str = "/"):  # noqa: A002 (the query name)
    """The login form; on a first run (no account yet) the one-time setup page instead (routes/setup)."""
    if state.setup.pending(session):
        return RedirectResponse("/setup", status_code=status.HTTP_303_SEE_OTHER)
    return _login_page(request, next)


def set_session_cookie(request: Request, response: Response, session: Session, user: models.User,
                       hours: float) -> None:
    """Log ``user`` in on ``response``: a new browser session and its cookie."""
    secret, _ = accounts.start_session(session, user=user, hours=hours)
    response.set_cookie(SESSION_COOKIE, secret, max_age=int(hours * 3600), path="/",
                        httponly=True, samesite="lax", secure=request.url.scheme == "https")


@router.post("/login", include_in_schema=False)
def login(request: Request, state: StateDep, session: SessionDep, username: Annotated[str, Form(max_length=64)],
          password: Annotated[str, Form(max_length=1000)], next: Annotated[str, Form(max_length=2000)] = "/"):  # noqa: A002
    address = request.client.host if request.client else "unknown"
    if _cross_site(request):
        return _login_page(request, next, "This login form was sent from another site; log in here.", 403)
    try:
        user = logins.log_in(session, username, password, address, max_failures=state.settings.login_max_failures,
                             window_s=state.settings.login_window_s, denials=state.denials)
    except (logins.Throttled, limits.Busy) as exc:
        page = _login_page(request, next, exc.detail, exc.status_code)
        page.headers["Retry-After"] = str(exc.retry_after)
        return page
    if user is None:
        return _login_page(request, next, "Wrong username or password.", 401)
    response = RedirectResponse(_safe_next(next), status_code=status.HTTP_303_SEE_OTHER)
    set_session_cookie(request, response, session, user, state.settings.session_hours)
    return response


@router.post("/logout", include_in_schema=False)
def logout(request: Request, session: SessionDep) -> RedirectResponse:
    secret = request.cookies.get(SESSION_COOKIE)
    if secret:
        accounts.end_session(session, secret)
    response = RedirectResponse("/login", status_code=status.HTTP_303_SEE_OTHER)
    response.delete_cookie(SESSION_COOKIE, path="/")
    return response


@router.get("/api/me", response_model=UserPublic)
def me(user: CurrentUser) -> UserPublic:
    return UserPublic.model_validate(user)


@router.post("/api/tokens", response_model=TokenCreated, status_code=status.HTTP_201_CREATED)
def create_token(data: TokenCreate, request: Request, user: CurrentUser, session: SessionDep) -> TokenCreated:
    """A bearer token for the caller (for scripts); only its hash is kept, so save it now. It expires after
    ``expires_days``; one made from a browser session also ends with that session. Only a browser session (or an
    admin's token) makes tokens: a token made with a token expires no later than it and is revoked with it."""
    session_id = getattr(request.state, "session_id", None)
    from_session = session.get(models.UserSession, session_id) if session_id is not None else None
    token_id = getattr(request.state, "token_id", None)
    from_token = session.get(models.ApiToken, token_id) if token_id is not None else None
    secret = accounts.create_token(session, user=user, name=data.name, days=data.expires_days,
                                   from_session=from_session, from_token=from_token)
    row = accounts.token_for_secret(session, secret)
    return TokenCreated(token=secret, name=row.name, expires_at=row.expires_at)


@router.get("/api/tokens", response_model=list[TokenPublic])
def list_tokens(user: CurrentUser, session: SessionDep, everyone: bool = False) -> list[TokenPublic]:
    """The caller's tokens, newest first (``everyone=true``: all users' tokens, admins only)."""
    if everyone and user.role != "admin":
        raise HTTPException(403, "only an admin may list everyone's tokens")
    return [accounts.public_token(t) for t in accounts.list_tokens(session, None if everyone else user)]


@router.delete("/api/tokens/{token_id}", response_model=TokenPublic)
def revoke_token(token_id: int, user: CurrentUser, session: SessionDep) -> TokenPublic:
    """Revoke one of the caller's tokens (an admin: anyone's); it stops working at once."""
    return accounts.public_token(accounts.revoke_token(session, token_id, by=user))


@router.get("/api/users", response_model=list[UserPublic])
def list_users(session: SessionDep) -> list[UserPublic]:
    return [UserPublic.model_validate(u) for u in accounts.list_users(session)]


@router.post("/api/users", response_model=UserPublic, status_code=status.HTTP_201_CREATED)
def create_user(data: UserCreate, user: CurrentUser, session: SessionDep) -> UserPublic:
    row = accounts.create_user(session, username=data.username, role=data.role, password=data.password,
                               actor=user.username)
    return UserPublic.model_validate(row)


@router.post("/api/users/{user_id}/disable", response_model=UserPublic)
def disable_user(user_id: int, user: CurrentUser, session: SessionDep) -> UserPublic:
    """Disable an account: its sessions end and its tokens are revoked at once (not the last enabled admin)."""
    return UserPublic.model_validate(accounts.set_disabled(session, accounts.get_user_by_id(session, user_id), True,
                                                           actor=user.username))


@router.post("/api/users/{user_id}/enable", response_model=UserPublic)
def enable_user(user_id: int, user: CurrentUser, session: SessionDep) -> UserPublic:
    """Enable an account again (its old tokens stay revoked)."""
    return UserPublic.model_validate(accounts.set_disabled(session, accounts.get_user_by_id(session, user_id), False,
                                                           actor=user.username))
