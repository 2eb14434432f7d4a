"""First-run setup page (issue 38): /setup makes the first admin with the one-time code from the server's log,
logs the browser in and is gone afterwards (app.services.first_run)."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Form, Request, status
from fastapi.responses import HTMLResponse, RedirectResponse

from app.deps import SessionDep, StateDep
from app.routes.auth import set_session_cookie
from app.services import accounts
from app.services.errors import NotFound, ServiceError

router = APIRouter(tags=["accounts"])


def _page(request: Request, error: str = "", username: str = "admin", code: int = 200) -> HTMLResponse:
    return request.app.state.templates.TemplateResponse(
        request, "setup.html", {"error": error, "username": username, "min_password": accounts.MIN_PASSWORD},
        status_code=code)


@router.get("/setup", response_class=HTMLResponse, include_in_schema=False)
def setup_page(request: Request, state: StateDep, session: SessionDep) -> HTMLResponse:
    """The form while no account exists; 404 once the installation is set up."""
    if not state.setup.pending(session):
        raise NotFound("this installation is set up already: log in at /login")
    return _page(request)


@router.post("/setup", include_in_schema=False)
def setup(request: Request, state: StateDep, session: SessionDep, code: Annotated[str, Form(max_length=200)],
          username: Annotated[str, Form(max_length=64)], password: Annotated[str, Form(max_length=1000)]):
    """Make the first admin (the one-time ``code`` from the log), log in, go to the flights."""
    try:
        user = state.setup.create_admin(session, code=code, username=username, password=password)
    except NotFound:
        raise
    except ServiceError as exc:
        return _page(request, exc.detail, username, exc.status_code)
    response = RedirectResponse("/", status_code=status.HTTP_303_SEE_OTHER)
    set_session_cookie(request, response, session, user, state.settings.session_hours)
    return response
