"""FastAPI dependencies: the app's state (settings, storage, job queue, model), a session per request and the
current user (``CurrentUser``).

Typed aliases keep route signatures short; missing rows are the services' NotFound (a JSON 404).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from typing import Annotated

from fastapi import Depends, HTTPException, Request
from sqlalchemy.orm import Session, sessionmaker

from app import models
from app.config import Settings
from app.services.predictions import ModelHandle
from app.storage import Storage
from app.tasks import JobQueue


@dataclass
class AppState:
    """Everything the lifespan builds once per app."""

    settings: Settings
    session_factory: sessionmaker[Session]
    storage: Storage
    model: ModelHandle
    worker: JobQueue  # app.tasks: the embedded Worker, or the sender of Celery messages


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
