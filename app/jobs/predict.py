"""The ``predict`` job kind: segment one image (``app.services.predictions.run``)."""

from __future__ import annotations

from collections.abc import Callable

from sqlalchemy.orm import Session

from app import models
from app.jobs.registry import Runtime, register
from app.services import predictions
from app.vocabulary import JobKind


@register(JobKind.PREDICT)
def run(session: Session, job: models.Job, rt: Runtime, stopping: Callable[[], bool]) -> None:
    predictions.run(session, rt.storage, rt.model, job)
