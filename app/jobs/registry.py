"""The job kinds and their runners: each kind's module (``app/jobs/predict.py``, ``video.py``, ``retrain.py``)
registers its runner with ``@register(kind)``; the embedded worker and Celery workers find it with
:func:`runner_for` (``app/jobs/__init__.py`` imports every kind's module once, so importing any part of the
package registers them all).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from sqlalchemy.orm import Session, sessionmaker

from app import models
from app.config import Settings
from app.services.predictions import ModelHandle
from app.storage import Storage


@dataclass(frozen=True)
class Runtime:
    """What job runners use besides their job: the server's settings, database, files and loaded model."""

    settings: Settings
    session_factory: sessionmaker[Session]
    storage: Storage
    model: ModelHandle


Runner = Callable[[Session, models.Job, Runtime, Callable[[], bool]], None]
"""``runner(session, claimed job, runtime, stopping)``: does the job and finishes it (``jobs.finish``), or stops it
(``jobs.stop``: a cancel, or ``stopping()`` true: the process shuts down); raises on failure."""

_RUNNERS: dict[str, Runner] = {}


class UnknownKind(LookupError):
    """A job of a kind no module registered (a row written by a newer version, or by hand): that job fails."""


def register(kind: str) -> Callable[[Runner], Runner]:
    """``@register(JobKind.X)`` above the runner of kind X (one runner per kind)."""

    def add(runner: Runner) -> Runner:
        if kind in _RUNNERS:
            raise ValueError(f"job kind {kind!r} already has a runner ({_RUNNERS[kind].__module__})")
        _RUNNERS[kind] = runner
        return runner

    return add


def runner_for(kind: str) -> Runner:
    """The runner of ``kind``; :class:`UnknownKind` (which fails the job, not the worker) when there is none."""
    try:
        return _RUNNERS[kind]
    except KeyError:
        raise UnknownKind(f"no runner for job kind {kind!r} (known: {', '.join(kinds())})") from None


def kinds() -> tuple[str, ...]:
    """The registered kinds, sorted."""
    return tuple(sorted(_RUNNERS))
