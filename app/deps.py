"""FastAPI dependencies: the app's state (settings, storage, job queue, model), a session per request and the
current user (``CurrentUser``).

Typed aliases keep route signatures short; missing rows are the services' NotFound (a JSON 404).
"""

from __future__ import annotations

from collections.abc import AsyncIterator, Callable, Iterator
from dataclasses import dataclass
from typing import Annotated

from fastapi import Depends, HTTPException, Request
from sqlalchemy.orm import Session, sessionmaker

from app import models
from app.config import Settings
from app.jobs.queue import JobQueue
from app.request_body import MASK_BYTES, MultipartForm, read_multipart
from app.services.denials import DenialLog
from app.services.first_run import FirstRun
from app.services.predictions import ModelHandle
from app.services.signing import Signer
from app.storage import Storage


@dataclass
class AppState:
    """Everything the lifespan builds once per app."""

    settings: Settings
    session_factory: sessionmaker[Session]
    storage: Storage
    model: ModelHandle
    worker: JobQueue  # app.jobs.queue: the embedded Worker, or the sender of Celery messages
    denials: DenialLog  # aggregated audit of refused attempts
    signer: Signer  # the installation's report-signing key
    audit_chain: dict  # the start-up check of the audit hash chain (app.services.audit.verify_chain)
    setup: FirstRun  # the first-run setup code while no account exists (app.services.first_run)


def get_state(request: Request) -> AppState:
    return request.app.state.groundrisk


def get_session(state: Annotated[AppState, Depends(get_state)]) -> Iterator[Session]:
    with state.session_factory() as session:
        yield session


StateDep = Annotated[AppState, Depends(get_state)]
SessionDep = Annotated[Session, Depends(get_session)]


def get_current_user(request: Request, session: SessionDep) -> models.User:
    """The logged-in user (``app.security`` put its id on the request); 401 on a public route without one."""
    user_id = getattr(request.state, "user_id", None)
    user = session.get(models.User, user_id) if user_id is not None else None
    if user is None:
        raise HTTPException(401, "login required")
    return user


CurrentUser = Annotated[models.User, Depends(get_current_user)]
"""The ``User`` row of the caller; ``user.username`` is the ``actor`` of audit events."""


def _multipart(file_cap: Callable[[Settings], int]):
    async def form(request: Request, state: StateDep) -> AsyncIterator[MultipartForm]:
        parsed = await read_multipart(request, state.settings.temp_dir, file_cap(state.settings))
        try:
            yield parsed
        finally:
            parsed.close()

    return form


UploadForm = Annotated[MultipartForm, Depends(_multipart(lambda settings: settings.max_upload_bytes))]
"""The upload's multipart body, streamed to the data dir (files over ``max_upload_bytes`` marked, not kept)."""
MediaUploadForm = Annotated[MultipartForm, Depends(_multipart(lambda s: max(s.max_upload_bytes, s.max_ortho_bytes)))]
"""A flight's media upload: files up to the larger of ``max_upload_bytes`` and ``max_ortho_bytes`` kept (on disk),
as an orthomosaic may be larger than an image; the service refuses an image over ``max_upload_bytes`` unread."""
MaskForm = Annotated[MultipartForm, Depends(_multipart(lambda settings: MASK_BYTES))]
"""A label save's multipart body (the mask PNG up to ``MASK_BYTES``)."""


def multipart_body(fields: dict[str, dict], required: list[str]) -> dict:
    """``openapi_extra`` describing a multipart body read by :data:`UploadForm` / :data:`MaskForm`."""
    return {"requestBody": {"required": True, "content": {"multipart/form-data": {"schema": {
        "type": "object", "properties": fields, "required": required}}}}}
