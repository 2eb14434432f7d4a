"""The ``video`` job kind: analyse a video frame by frame, cancellable and resumable
(``app.services.video_execution.run``)."""

from __future__ import annotations

from collections.abc import Callable

from sqlalchemy.orm import Session

from app import models
from app.jobs.registry import Runtime, register
from app.services import video_execution
from app.vocabulary import JobKind


@register(JobKind.VIDEO)
def run(session: Session, job: models.Job, rt: Runtime, stopping: Callable[[], bool]) -> None:
    video_execution.run(session, rt.storage, rt.model, job, rt.session_factory, stopping, rt.settings.max_pixels)
