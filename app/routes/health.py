"""GET /healthz: is the server up, and which model (if any) runs the jobs."""

from __future__ import annotations

from fastapi import APIRouter
from sqlalchemy import text

import app
from app.deps import SessionDep, StateDep
from app.schemas import Health

router = APIRouter(tags=["health"])


@router.get("/healthz", response_model=Health)
def healthz(state: StateDep, session: SessionDep) -> Health:
    session.execute(text("SELECT 1"))
    seg = state.model.segmenter
    model = {"name": seg.card.name, "version": seg.card.version, "sha256": seg.card.sha256} if seg else None
    return Health(ok=True, model=model, model_status=state.model.status, version=app.__version__)
