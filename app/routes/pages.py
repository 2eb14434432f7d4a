"""HTML pages (Jinja, autoescaped); each has a JSON twin under /api that its ES module fetches."""

from __future__ import annotations

from fastapi import APIRouter, Request
from fastapi.responses import HTMLResponse
from fastapi.templating import Jinja2Templates

from app import models, policy
from app.deps import CurrentUser, SessionDep, StateDep
from app.risk.taxonomy import CLASSES, LEVELS
from app.services import flights, labels, media, risk_tables, work_inbox
from app.services.video import runs as video_runs

router = APIRouter(include_in_schema=False)
TAXONOMY = {
    "classes": [{"id": c.id, "name": c.name, "color": list(c.color)} for c in CLASSES],
    "levels": [{"level": lv.level, "name": lv.name, "color": list(lv.color), "definition": lv.definition}
               for lv in LEVELS],
}


def base_context(request: Request) -> dict:
    """What every template (error pages included) sees: model status, the taxonomy, the caller + CSRF token, and
    ``can(METHOD, path template)``: whether the caller's role may call a route (``app.policy``), so a page shows
    only the controls its reader can use."""
    model = request.app.state.groundrisk.model
    who = request.state  # set by app.security for a logged-in caller
    role = getattr(who, "role", None)
    return {"model_status": model.status, "model_ok": model.segmenter is not None, "classes": CLASSES,
            "levels": LEVELS, "taxonomy": TAXONOMY, "username": getattr(who, "username", None),
            "role": role, "csrf_token": getattr(who, "csrf_token", None),
            "can": lambda method, path: role in (policy.allowed_roles(method, path) or ())}


def _page(request: Request, name: str, **context) -> HTMLResponse:
    templates: Jinja2Templates = request.app.state.templates
    return templates.TemplateResponse(request, name, context)


@router.get("/", response_class=HTMLResponse)
def index(request: Request, session: SessionDep) -> HTMLResponse:
    return _page(request, "index.html", flights=flights.public_list(session))


@router.get("/flights/{flight_id}", response_class=HTMLResponse)
def flight_page(flight_id: int, request: Request, session: SessionDep) -> HTMLResponse:
    flight = flights.get(session, flight_id)
    return _page(request, "flight.html", flight=flight, critical_area=flights.ua_critical_area(flight))


@router.get("/media/{media_id}", response_class=HTMLResponse)
def viewer_page(media_id: int, request: Request, session: SessionDep) -> HTMLResponse:
    row = media.get(session, media_id)
    if row.kind == "video":  # the timeline page (issue 8): frames, plot, annotated video
        return _page(request, "timeline.html", media=row, flight=row.flight)
    if row.kind == "ortho":  # an orthomosaic: its tiles on a map (issue 37)
        return _page(request, "ortho.html", media=row, flight=row.flight)
    return _page(request, "viewer.html", media=row, flight=row.flight, frame=video_runs.frame_facts(session, row))


@router.get("/risk-tables", response_class=HTMLResponse)
def risk_tables_page(request: Request, session: SessionDep) -> HTMLResponse:
    return _page(request, "risk_tables.html", default=risk_tables.resolve(session))


@router.get("/review", response_class=HTMLResponse)
def review_page(request: Request, session: SessionDep) -> HTMLResponse:
    """The review inbox: every submitted label awaiting review, video frames included (issue 18)."""
    return _page(request, "review.html", items=labels.review_inbox(session))


@router.get("/inbox", response_class=HTMLResponse)
def inbox_page(request: Request, session: SessionDep, state: StateDep, user: CurrentUser) -> HTMLResponse:
    """The annotator's inbox (issue 38): their rejected labels with the reviewer's comment, their drafts (those
    carried to video frames submitted in one batch), and the unlabelled images most uncertain first."""
    return _page(request, "inbox.html", inbox=work_inbox.inbox(session, state.storage, user.username))


@router.get("/models", response_class=HTMLResponse)
def models_page(request: Request) -> HTMLResponse:
    """Model versions side by side with their card's figures; admins activate one, after a confirmation that
    shows the change from the active one (issue 38)."""
    return _page(request, "models.html")


@router.get("/account", response_class=HTMLResponse)
def account_page(request: Request, session: SessionDep) -> HTMLResponse:
    """One's API tokens; for admins also everyone's tokens and the users. ``session_ends_at``: when this browser
    session ends (naive UTC), the latest a token made here can expire (the form says so, issue 38)."""
    session_id = getattr(request.state, "session_id", None)
    row = session.get(models.UserSession, session_id) if session_id is not None else None
    ends = row.expires_at.isoformat(timespec="seconds") if row is not None else None
    return _page(request, "account.html", session_ends_at=ends)
