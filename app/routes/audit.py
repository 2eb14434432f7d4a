"""The audit trail, read-only: GET /api/audit (JSON, newest first, filters), GET /api/audit/chain (the hash chain
checked now) and the /audit page."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query, Request
from fastapi.responses import HTMLResponse

from app.deps import SessionDep
from app.models import utcnow
from app.schemas import AuditEventPublic
from app.services import audit

router = APIRouter(tags=["audit"])
Limit = Annotated[int, Query(ge=1, le=1000)]
Filter = Annotated[str | None, Query(max_length=64)]
BeforeId = Annotated[int | None, Query(ge=1, le=2**62, description="page: events with a smaller id")]


@router.get("/api/audit", response_model=list[AuditEventPublic])
def list_events(session: SessionDep, actor: Filter = None, object_type: Filter = None, object_id: Filter = None,
                limit: Limit = 200, before_id: BeforeId = None) -> list[AuditEventPublic]:
    """Every change: who, when, action, object, before/after version ids (no API edits or deletes it)."""
    rows = audit.listing(session, actor=actor, object_type=object_type, object_id=object_id, limit=limit,
                         before_id=before_id)
    return [AuditEventPublic.model_validate(r) for r in rows]


@router.get("/api/audit/chain")
def check_chain(session: SessionDep) -> dict:
    """The audit trail's hash chain checked now, every event (as ``groundrisk audit verify``): ``ok`` with the
    counts (``events``, ``chained``, ``legacy``, ``keyed``), or where it breaks (``broken_at``, ``reason``);
    ``checked_at``: when (UTC)."""
    return audit.verify_chain(session) | {"checked_at": utcnow().isoformat(timespec="seconds")}


@router.get("/audit", response_class=HTMLResponse, include_in_schema=False)
def audit_page(request: Request, session: SessionDep, actor: Filter = None, object_type: Filter = None,
               before_id: BeforeId = None) -> HTMLResponse:
    events = audit.listing(session, actor=actor, object_type=object_type, before_id=before_id, limit=200)
    return request.app.state.templates.TemplateResponse(
        request, "audit.html", {"events": events, "actor": actor or "", "object_type": object_type or ""})
