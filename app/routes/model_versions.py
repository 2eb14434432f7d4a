"""Model versions: list, activate (admin), retrain from accepted labels in the background (admin)."""

from __future__ import annotations

from fastapi import APIRouter, Request
from pydantic import BaseModel, ConfigDict, Field

from app.deps import CurrentUser, SessionDep, StateDep
from app.schemas import ModelVersionPublic
from app.services import model_versions

router = APIRouter(prefix="/api/models", tags=["models"])


@router.get("", response_model=list[ModelVersionPublic])
def list_models(session: SessionDep) -> list[ModelVersionPublic]:
    """Every registered model version (one is active: new predictions use it)."""
    return [ModelVersionPublic.model_validate(r) for r in model_versions.list_all(session)]


@router.post("/{version_id}/activate", response_model=ModelVersionPublic)
def activate_model(version_id: int, session: SessionDep, state: StateDep, user: CurrentUser) -> ModelVersionPublic:
    row = model_versions.activate(session, state.model, version_id, actor=user.username,
                                  threads=state.settings.threads)
    return ModelVersionPublic.model_validate(row)


class RetrainRequest(BaseModel):
    model_config = ConfigDict(extra="forbid")
    epochs: int = Field(default=2, ge=1, le=1000)
    max_minutes: float = Field(default=30.0, gt=0, le=24 * 60)
    flight: int | None = None


def _runner(request: Request, state: StateDep):
    from app.retrain_worker import RetrainWorker

    if not hasattr(request.app.state, "retrain_worker"):
        request.app.state.retrain_worker = RetrainWorker(state.session_factory, state.storage, state.settings.data_dir,
                                                         state.settings.threads)
    return request.app.state.retrain_worker


@router.post("/retrain", status_code=202)
def start_retrain(body: RetrainRequest, request: Request, state: StateDep, user: CurrentUser) -> dict:
    """Fine-tune the active model on accepted labels in the background (one run at a time); poll GET. The base
    training set is the server's ``GROUNDRISK_TRAINING_DATA`` (a request cannot name a server path)."""
    return _runner(request, state).start(actor=user.username, epochs=body.epochs, max_minutes=body.max_minutes,
                                         flight_id=body.flight, data_root=str(state.settings.training_data))


@router.get("/retrain")
def retrain_status(request: Request, state: StateDep) -> dict:
    """The background retraining's state: idle, running, done (with model_version) or failed (with error)."""
    return _runner(request, state).status
