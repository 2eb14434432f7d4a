"""The project's one vocabulary: job and prediction statuses, job kinds, media kinds, label states, roles and the
rendered layers, as StrEnums.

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
    ORTHO = "ortho"


class MediaKind(StrEnum):
    """An upload (image, video, orthomosaic: a large georeferenced GeoTIFF run window by window) or a sampled video
    frame (a media from the moment it is sampled)."""

    IMAGE = "image"
    VIDEO = "video"
    FRAME = "frame"
    ORTHO = "ortho"


class Layer(StrEnum):
    """A map the server renders for a media (``/api/media/{id}/layers/{layer}.png``): its classes, risk levels,
    confidence, the risk drawn over the image, and a video frame's remembered risk (the temporal memory)."""

    CLASS = "class"
    RISK = "risk"
    CONFIDENCE = "confidence"
    OVERLAY = "overlay"
    REMEMBERED = "remembered"


class DataKind(StrEnum):
    """A grey data PNG of raw values for the hover readout (``/api/media/{id}/data/{kind}.png``)."""

    CLASSES = "classes"
    CONFIDENCE = "confidence"
    RISK = "risk"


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
