"""The project's one vocabulary: job and prediction statuses, job kinds, label states and roles, as StrEnums.

Members are strings (``JobStatus.DONE == "done"``), so the database, JSON and templates keep the plain words;
code names them from here instead of spelling literals. ``app.policy`` builds its role groups from
:class:`Role`, ``app.schemas`` validates API fields with these enums.
"""

from __future__ import annotations

from enum import StrEnum


class JobStatus(StrEnum):
    """A job's and its prediction's status; ``cancelling`` / ``cancelled`` only for cancellable kinds."""

    QUEUED = "queued"
    RUNNING = "running"
    DONE = "done"
    FAILED = "failed"
    CANCELLING = "cancelling"
    CANCELLED = "cancelled"


ACTIVE = (JobStatus.QUEUED, JobStatus.RUNNING, JobStatus.CANCELLING)
"""A job in one of these still holds its media (no second run, no delete)."""


class JobKind(StrEnum):
    PREDICT = "predict"
    VIDEO = "video"
    RETRAIN = "retrain"


class LabelStatus(StrEnum):
    """A label version's review state."""

    DRAFT = "draft"
    SUBMITTED = "submitted"
    ACCEPTED = "accepted"
    REJECTED = "rejected"


class Role(StrEnum):
    ADMIN = "admin"
    ANALYST = "analyst"
    ANNOTATOR = "annotator"
    REGULATOR = "regulator"
