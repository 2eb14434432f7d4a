"""Login/logout pages, the caller (/api/me), API tokens for oneself, and user admin (/api/users)."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Form, Request, status
from fastapi.responses import HTMLResponse, RedirectResponse

from app.deps import CurrentUser, SessionDep, StateDep
from app.schemas import TokenCreate, TokenCreated, UserCreate, UserPublic
from app.security import SESSION_COOKIE
from app.services import accounts, logins

router = APIRouter(tags=["accounts"])


def _safe_next(target: str | None) -> str:
    """Only same-site paths: '/x', never '//host' or '/\\host' or a scheme."""
    if not target or not target.startswith("/") or target.startswith(("//", "/\\")):
        return "/"
    return target


def _login_page(request: Request, next_: str, error: str = "", code: int = 200) -> HTMLResponse:
    return request.app.state.templates.TemplateResponse(
        request, "login.html", {"next": _safe_next(next_), "error": error}, status_code=code)


@router.get("/login", response_class=HTMLResponse, include_in_schema=False)
def login_page(request: Request, next: str = "/") -> HTMLResponse:  # noqa: A002 (the query name)
    return _login_page(request, next)


@router.post("/login", include_in_schema=False)
def login(request: Request, state: StateDep, session: SessionDep, username: Annotated[str, Form(max_length=64)],
          password: Annotated[str, Form(max_length=1000)], next: Annotated[str, Form(max_length=2000)] = "/"):  # noqa: A002
    address = request.client.host if request.client else "unknown"
    try:
        user = logins.log_in(session, username, password, address, max_failures=state.settings.login_max_failures,
                             window_s=state.settings.login_window_s)
    except logins.Throttled as exc:
        page = _login_page(request, next, exc.detail, exc.status_code)
        page.headers["Retry-After"] = str(exc.retry_after)
        return page
    if user is None:
        return _login_page(request, next, "Wrong username or password.", 401)
    secret, _ = accounts.start_session(session, user=user, hours=state.settings.session_hours)
    response = RedirectResponse(_safe_next(next), status_code=status.HTTP_303_SEE_OTHER)
    response.set_cookie(SESSION_COOKIE, secret, max_age=int(state.settings.session_hours * 3600), path="/",
                        httponly=True, samesite="lax", secure=request.url.scheme == "https")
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
def create_token(data: TokenCreate, user: CurrentUser, session: SessionDep) -> TokenCreated:
    """A bearer token for the caller (for scripts); only its hash is kept, so save it now."""
    return TokenCreated(token=accounts.create_token(session, user=user, name=data.name), name=data.name)


@router.get("/api/users", response_model=list[UserPublic])
def list_users(session: SessionDep) -> list[UserPublic]:
    return [UserPublic.model_validate(u) for u in accounts.list_users(session)]


@router.post("/api/users", response_model=UserPublic, status_code=status.HTTP_201_CREATED)
def create_user(data: UserCreate, user: CurrentUser, session: SessionDep) -> UserPublic:
    row = accounts.create_user(session, username=data.username, role=data.role, password=data.password,
                               actor=user.username)
    return UserPublic.model_validate(row)
