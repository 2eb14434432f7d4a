"""GET /healthz: is the server up, are the embedded worker's lanes alive (503 when one is not), and which model
(if any) runs the jobs."""

from __future__ import annotations

from fastapi import APIRouter, Response
from sqlalchemy import text

import app
from app.deps import SessionDep, StateDep
from app.schemas import Health

router = APIRouter(tags=["health"])


@router.get("/healthz", response_model=Health)
def healthz(state: StateDep, session: SessionDep, response: Response) -> Health:
    session.execute(text("SELECT 1"))
    seg = state.model.segmenter
    model = {"name": seg.card.name, "version": seg.card.version, "sha256": seg.card.sha256} if seg else None
    workers = state.worker.health()
    ok = workers is None or workers["ok"]
    if not ok:
        response.status_code = 503
    return Health(ok=ok, model=model, model_status=state.model.status, version=app.__version__, workers=workers)
