"""FastAPI dependencies: the app's state (settings, storage, worker, model) and a session per request.

Typed aliases keep route signatures short; missing rows are the services' NotFound (a JSON 404).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from typing import Annotated

from fastapi import Depends, Request
from sqlalchemy.orm import Session, sessionmaker

from app.config import Settings
from app.services.predictions import ModelHandle
from app.storage import Storage
from app.worker import Worker


@dataclass
class AppState:
    """Everything the lifespan builds once per app."""

    settings: Settings
    session_factory: sessionmaker[Session]
    storage: Storage
    model: ModelHandle
    worker: Worker


def get_state(request: Request) -> AppState:
    return request.app.state.groundrisk


def get_session(state: Annotated[AppState, Depends(get_state)]) -> Iterator[Session]:
    with state.session_factory() as session:
        yield session


StateDep = Annotated[AppState, Depends(get_state)]
SessionDep = Annotated[Session, Depends(get_session)]
