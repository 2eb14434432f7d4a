"""Risk table versions: list, create (a new version), get, export as JSON, make default."""

from __future__ import annotations

import re

from fastapi import APIRouter, status
from fastapi.responses import JSONResponse

from app.deps import CurrentUser, SessionDep
from app.schemas import RiskTableCreate, RiskTablePublic
from app.services import risk_tables

router = APIRouter(prefix="/api/risk-tables", tags=["risk tables"])


@router.get("", response_model=list[RiskTablePublic])
def list_tables(session: SessionDep) -> list[RiskTablePublic]:
    return [risk_tables.public(session, t) for t in risk_tables.list_all(session)]


@router.post("", response_model=RiskTablePublic, status_code=status.HTTP_201_CREATED)
def create_table(data: RiskTableCreate, session: SessionDep, user: CurrentUser) -> RiskTablePublic:
    """Store ``entries`` as the next version of ``name`` (versions are immutable)."""
    return risk_tables.public(session, risk_tables.create_version(session, data, actor=user.username))


@router.get("/{table_id}", response_model=RiskTablePublic)
def get_table(table_id: int, session: SessionDep) -> RiskTablePublic:
    return risk_tables.public(session, risk_tables.get(session, table_id))


@router.get("/{table_id}/export")
def export_table(table_id: int, session: SessionDep) -> JSONResponse:
    """The table as a downloadable JSON file (importable with POST /api/risk-tables)."""
    t = risk_tables.public(session, risk_tables.get(session, table_id))
    body = t.model_dump(mode="json", include={"id", "name", "version", "note", "entries"})
    filename = re.sub(r"[^A-Za-z0-9._-]+", "_", f"risk-table-{t.name}-v{t.version}.json")
    return JSONResponse(body, headers={"Content-Disposition": f'attachment; filename="{filename}"'})


@router.post("/{table_id}/default", response_model=RiskTablePublic)
def make_default(table_id: int, session: SessionDep, user: CurrentUser) -> RiskTablePublic:
    return risk_tables.public(session, risk_tables.set_default(session, table_id, actor=user.username))
