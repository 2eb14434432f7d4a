"""Model versions: list, activate (admin), retrain from accepted labels as a background job (admin)."""

from __future__ import annotations

from fastapi import APIRouter
from pydantic import BaseModel, ConfigDict, Field

from app.deps import CurrentUser, SessionDep, StateDep
from app.schemas import ModelVersionPublic
from app.services import job_kinds, labels, model_versions, retraining

router = APIRouter(prefix="/api/models", tags=["models"])


@router.get("", response_model=list[ModelVersionPublic])
def list_models(session: SessionDep) -> list[ModelVersionPublic]:
    """Every registered model version (one is active: new predictions use it), with ``card``: what its model
    card says it scored on its validation set (class and risk mIoU, person IoU, level 4/5 and people called
    safe, images, images/s, the CPU), side by side on the Models page."""
    return [ModelVersionPublic.model_validate(r).model_copy(update={"card": model_versions.card_figures(r)})
            for r in model_versions.list_all(session)]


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


@router.post("/retrain", status_code=202)
def start_retrain(body: RetrainRequest, session: SessionDep, user: CurrentUser) -> dict:
    """Queue a job that fine-tunes the active model on accepted labels (one at a time: while one is queued or
    running, that one is answered); poll GET, or the job (``job.progress``, ``job.stage``); cancel it with POST
    /api/jobs/{id}/cancel. The base training set is the server's ``GROUNDRISK_TRAINING_DATA`` (a request cannot
    name a server path)."""
    job, _ = retraining.enqueue(session, epochs=body.epochs, max_minutes=body.max_minutes, flight_id=body.flight,
                                actor=user.username)
    return job_kinds.retrain_state(session, job)


@router.get("/retrain")
def retrain_status(session: SessionDep) -> dict:
    """The newest retrain job: ``state`` idle (none yet), queued, running, cancelling, cancelled, done (with
    ``model_version``) or failed (with ``error``), and the ``job``; ``accepted_labels``: how many a retrain
    would train on now, ``min_labels``: the fewest that give it a held-out check (fewer: its verdict is
    'untested')."""
    return job_kinds.retrain_state(session, retraining.latest_job(session)) | {
        "accepted_labels": len(labels.accepted(session)), "min_labels": retraining.MIN_LABELS_TO_HOLD_OUT}
