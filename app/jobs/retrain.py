"""The ``retrain`` job kind: fine-tune the active model on accepted labels and register the result, cancellable
and resumable from its checkpoint (``app.services.retraining.run``)."""

from __future__ import annotations

from collections.abc import Callable

from sqlalchemy.orm import Session

from app import models
from app.jobs.registry import Runtime, register
from app.services import retraining
from app.vocabulary import JobKind


@register(JobKind.RETRAIN)
def run(session: Session, job: models.Job, rt: Runtime, stopping: Callable[[], bool]) -> None:
    retraining.run(session, rt.storage, rt.settings, job, stopping)
