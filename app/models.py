"""ORM tables: Flight, Media, Prediction, RiskTable (immutable versions), Job; User, ApiToken, UserSession,
AuditEvent (append-only).

Files (images, previews, masks, confidence maps) live under the data dir and are referenced by their
sha256 names; rows hold metadata and provenance only.
"""

from __future__ import annotations

from datetime import UTC, datetime

from sqlalchemy import (
    JSON,
    BigInteger,
    Boolean,
    DateTime,
    Float,
    ForeignKey,
    Index,
    Integer,
    String,
    Text,
    UniqueConstraint,
    false,
    text,
)
from sqlalchemy.orm import Mapped, mapped_column, relationship

from app.db import Base

ACTIVE_RETRAIN = "kind = 'retrain' AND status IN ('queued', 'running', 'cancelling')"
"""The rows ``ix_job_one_active_retrain`` keeps to one (migration 0013 has the same condition)."""


def utcnow() -> datetime:
    """Naive UTC now (SQLite stores no zone)."""
    return datetime.now(UTC).replace(tzinfo=None)


class Flight(Base):
    """A named set of media from one flight."""

    __tablename__ = "flight"
    id: Mapped[int] = mapped_column(primary_key=True)
    name: Mapped[str] = mapped_column(String(200))
    altitude_m: Mapped[float | None] = mapped_column(Float)
    camera: Mapped[str | None] = mapped_column(String(200))
    # camera geometry for the ground scale (0005); altitude_m is the height above ground
    sensor_width_mm: Mapped[float | None] = mapped_column(Float)
    focal_length_mm: Mapped[float | None] = mapped_column(Float)
    # the UA for its critical area (0012; app.risk.critical_area): characteristic dimension, max speed, mass
    ua_dimension_m: Mapped[float | None] = mapped_column(Float)
    ua_speed_ms: Mapped[float | None] = mapped_column(Float)
    ua_mass_kg: Mapped[float | None] = mapped_column(Float)
    notes: Mapped[str] = mapped_column(Text, default="")
    # the operational volume (0017; app.services.geo.set_volume): geometry (GeoJSON, EPSG:4326), filename, by, at
    operational_volume: Mapped[dict | None] = mapped_column(JSON)
    created_at: Mapped[datetime] = mapped_column(DateTime, default=utcnow)
    media: Mapped[list[Media]] = relationship(back_populates="flight", order_by="Media.id")


class Media(Base):
    """One uploaded image or video (``kind``), or a sampled video frame (kind ``frame``, app.services.video.runs):
    its file is ``images/<sha256>`` (a video's ``video/<sha256>``). A frame media belongs to its video frame,
    ``video_media_id`` and ``frame_index``, unique together (one media per frame, whichever run sampled it; the
    runs' temporal facts are its Frame rows); both are NULL for uploads."""

    __tablename__ = "media"
    __table_args__ = (Index("uq_media_video_frame", "video_media_id", "frame_index", unique=True),)
    id: Mapped[int] = mapped_column(primary_key=True)
    flight_id: Mapped[int] = mapped_column(ForeignKey("flight.id", ondelete="CASCADE"), index=True)
    kind: Mapped[str] = mapped_column(String(16), default="image")
    filename: Mapped[str] = mapped_column(String(255))
    mime: Mapped[str] = mapped_column(String(64))
    width: Mapped[int] = mapped_column(Integer)
    height: Mapped[int] = mapped_column(Integer)
    size_bytes: Mapped[int] = mapped_column(BigInteger)
    sha256: Mapped[str] = mapped_column(String(64), index=True)
    preview_sizes: Mapped[list[int]] = mapped_column(JSON, default=list)
    altitude_m: Mapped[float | None] = mapped_column(Float)
    camera: Mapped[str | None] = mapped_column(String(200))
    focal_length_mm: Mapped[float | None] = mapped_column(Float)
    taken_at: Mapped[str | None] = mapped_column(String(32))
    video: Mapped[dict | None] = mapped_column(JSON)  # kind 'video': codec, fps, frame_count, duration_s (0004);
    # kind 'frame': only ``propagated``, where its newest label was carried from (app.services.video.frames)
    video_media_id: Mapped[int | None] = mapped_column(  # kind 'frame': its video (0015)
        ForeignKey("media.id", ondelete="CASCADE", name="fk_media_video_media_id"))
    frame_index: Mapped[int | None] = mapped_column(Integer)  # kind 'frame': its index in the video (0015)
    georef: Mapped[dict | None] = mapped_column(JSON)  # uploads: app.geo.footprint.georeference (0016)
    # the labeller an image or frame is assigned to (0020; app.services.work_inbox.assign), None: nobody
    assignee: Mapped[str | None] = mapped_column(String(64), index=True)
    created_at: Mapped[datetime] = mapped_column(DateTime, default=utcnow)
    flight: Mapped[Flight] = relationship(back_populates="media")
    predictions: Mapped[list[Prediction]] = relationship(back_populates="media", order_by="Prediction.id")


class Prediction(Base):
    """Class mask + confidence of one media by one model (files named by their sha256)."""

    __tablename__ = "prediction"
    id: Mapped[int] = mapped_column(primary_key=True)
    media_id: Mapped[int] = mapped_column(ForeignKey("media.id", ondelete="CASCADE"), index=True)
    status: Mapped[str] = mapped_column(String(16), default="queued")
    model_name: Mapped[str | None] = mapped_column(String(200))
    model_version: Mapped[str | None] = mapped_column(String(100))
    model_sha256: Mapped[str | None] = mapped_column(String(64))
    model_version_id: Mapped[int | None] = mapped_column(ForeignKey("model_version.id"), index=True)  # 0003
    mask_sha256: Mapped[str | None] = mapped_column(String(64))
    confidence_sha256: Mapped[str | None] = mapped_column(String(64))
    probs_sha256: Mapped[str | None] = mapped_column(String(64))  # (C, h, w) uint8 class probabilities (0009)
    class_shares: Mapped[list[float] | None] = mapped_column(JSON)
    timings_ms: Mapped[dict | None] = mapped_column(JSON)
    scale: Mapped[dict | None] = mapped_column(JSON)  # ScalePlan.to_dict() it ran with (0009)
    domain: Mapped[dict | None] = mapped_column(JSON)  # DomainCheck.to_dict(); a video's: frames outside (0009)
    error: Mapped[str | None] = mapped_column(Text)
    created_at: Mapped[datetime] = mapped_column(DateTime, default=utcnow)
    finished_at: Mapped[datetime | None] = mapped_column(DateTime)
    media: Mapped[Media] = relationship(back_populates="predictions")
    job: Mapped[Job | None] = relationship(back_populates="prediction", uselist=False)


class RiskTable(Base):
    """One immutable version of a class -> level table; exactly one row may be the default."""

    __tablename__ = "risk_table"
    __table_args__ = (
        UniqueConstraint("name", "version"),
        Index("ix_risk_table_one_default", "is_default", unique=True, sqlite_where=text("is_default = 1"),
              postgresql_where=text("is_default")),
    )
    id: Mapped[int] = mapped_column(primary_key=True)
    name: Mapped[str] = mapped_column(String(100))
    version: Mapped[int] = mapped_column(Integer)
    note: Mapped[str] = mapped_column(Text, default="")
    levels: Mapped[list[int]] = mapped_column(JSON)
    author: Mapped[str] = mapped_column(String(100), default="")
    created_at: Mapped[datetime] = mapped_column(DateTime, default=utcnow)
    is_default: Mapped[bool] = mapped_column(Boolean, default=False)


class Job(Base):
    """A unit of background work, with progress, the error that stopped it and, while running, the heartbeat of
    its worker (``app.services.jobs``). ``kind`` 'predict' and 'video' work on a media and its prediction;
    'retrain' has neither: its options are ``params`` and what it made is ``result`` (0013); at most one retrain
    is queued, running or cancelling at a time."""

    __tablename__ = "job"
    __table_args__ = (
        Index("ix_job_one_active_retrain", "kind", unique=True, sqlite_where=text(ACTIVE_RETRAIN),
              postgresql_where=text(ACTIVE_RETRAIN)),
    )
    id: Mapped[int] = mapped_column(primary_key=True)
    kind: Mapped[str] = mapped_column(String(32), default="predict")
    status: Mapped[str] = mapped_column(String(16), default="queued", index=True)
    progress: Mapped[float] = mapped_column(Float, default=0.0)
    stage: Mapped[str] = mapped_column(String(64), default="")
    error: Mapped[str | None] = mapped_column(Text)
    attempts: Mapped[int] = mapped_column(Integer, default=0)
    media_id: Mapped[int | None] = mapped_column(ForeignKey("media.id", ondelete="CASCADE"), index=True)
    prediction_id: Mapped[int | None] = mapped_column(ForeignKey("prediction.id", ondelete="CASCADE"))
    params: Mapped[dict | None] = mapped_column(JSON)  # the job's options and who asked (0013)
    result: Mapped[dict | None] = mapped_column(JSON)  # what it made, e.g. a retrain's model version (0013)
    created_at: Mapped[datetime] = mapped_column(DateTime, default=utcnow)
    started_at: Mapped[datetime | None] = mapped_column(DateTime)
    heartbeat_at: Mapped[datetime | None] = mapped_column(DateTime)  # set by every claim and progress
    finished_at: Mapped[datetime | None] = mapped_column(DateTime)
    media: Mapped[Media | None] = relationship()
    prediction: Mapped[Prediction | None] = relationship(back_populates="job")


class User(Base):
    """An account; ``role`` is one of ``app.policy.ROLES``; the password is stored as an argon2 hash."""

    __tablename__ = "users"
    id: Mapped[int] = mapped_column(primary_key=True)
    username: Mapped[str] = mapped_column(String(64), unique=True)
    role: Mapped[str] = mapped_column(String(16))
    password_hash: Mapped[str] = mapped_column(String(255))
    disabled: Mapped[bool] = mapped_column(Boolean, default=False)
    created_at: Mapped[datetime] = mapped_column(DateTime, default=utcnow)


class ApiToken(Base):
    """A script's bearer token; only its sha256 is stored (the token is shown once, at creation). It ends when
    revoked, when it expires, when its user is disabled and, if made from a browser session, at that logout; one
    made with another token (by an admin) expires no later than that token and is revoked with it."""

    __tablename__ = "api_tokens"
    id: Mapped[int] = mapped_column(primary_key=True)
    user_id: Mapped[int] = mapped_column(ForeignKey("users.id", ondelete="CASCADE"), index=True)
    name: Mapped[str] = mapped_column(String(100), default="")
    token_sha256: Mapped[str] = mapped_column(String(64), unique=True)
    created_at: Mapped[datetime] = mapped_column(DateTime, default=utcnow)
    revoked_at: Mapped[datetime | None] = mapped_column(DateTime)
    expires_at: Mapped[datetime | None] = mapped_column(DateTime)  # None only on tokens from before expiry existed
    session_id: Mapped[int | None] = mapped_column(Integer, index=True)  # made from this browser session
    parent_id: Mapped[int | None] = mapped_column(Integer, index=True)  # made with this token (0019): ends with it
    user: Mapped[User] = relationship()

    def active(self, now: datetime) -> bool:
        return self.revoked_at is None and (self.expires_at is None or self.expires_at > now)


class UserSession(Base):
    """A browser login: the cookie holds a random id whose sha256 is stored here, with the CSRF token."""

    __tablename__ = "sessions"
    id: Mapped[int] = mapped_column(primary_key=True)
    user_id: Mapped[int] = mapped_column(ForeignKey("users.id", ondelete="CASCADE"), index=True)
    token_sha256: Mapped[str] = mapped_column(String(64), unique=True)
    csrf_token: Mapped[str] = mapped_column(String(64))
    created_at: Mapped[datetime] = mapped_column(DateTime, default=utcnow)
    expires_at: Mapped[datetime] = mapped_column(DateTime)
    user: Mapped[User] = relationship()


class LoginFailure(Base):
    """One failed login (app/services/logins.py): the username as lower case, the client address, when."""

    __tablename__ = "login_failures"
    id: Mapped[int] = mapped_column(primary_key=True)
    username: Mapped[str] = mapped_column(String(64), index=True)
    address: Mapped[str] = mapped_column(String(64))
    at: Mapped[datetime] = mapped_column(DateTime, default=utcnow, index=True)


class AuditEvent(Base):
    """One change (append-only; SQLite triggers refuse UPDATE and DELETE): who, when, what, versions."""

    __tablename__ = "audit_events"
    id: Mapped[int] = mapped_column(primary_key=True)
    at: Mapped[datetime] = mapped_column(DateTime, default=utcnow, index=True)
    actor: Mapped[str] = mapped_column(String(64), index=True)
    action: Mapped[str] = mapped_column(String(64))
    object_type: Mapped[str] = mapped_column(String(64))
    object_id: Mapped[str] = mapped_column(String(64))
    before: Mapped[str | None] = mapped_column(String(200))
    after: Mapped[str | None] = mapped_column(String(200))
    detail: Mapped[dict | None] = mapped_column(JSON)  # facts beyond before/after (counts, a claimed name)
    prev_sha256: Mapped[str | None] = mapped_column(String(64))  # the hash chain (app/services/audit.py)
    sha256: Mapped[str | None] = mapped_column(String(64))


class AuditChain(Base):
    """The head of the audit hash chain (one row, id 1): locked by each event's writer, so events chain in order."""

    __tablename__ = "audit_chain"
    id: Mapped[int] = mapped_column(primary_key=True)
    head_id: Mapped[int | None] = mapped_column(Integer)
    head_sha256: Mapped[str | None] = mapped_column(String(64))


class VideoRun(Base):
    """The sampling and memory options of one video analysis (its Prediction row carries status and model)."""

    __tablename__ = "video_run"
    prediction_id: Mapped[int] = mapped_column(ForeignKey("prediction.id", ondelete="CASCADE"), primary_key=True)
    media_id: Mapped[int] = mapped_column(ForeignKey("media.id", ondelete="CASCADE"), index=True)
    risk_table_id: Mapped[int] = mapped_column(ForeignKey("risk_table.id"))
    rate_fps: Mapped[float | None] = mapped_column(Float)  # None: every frame
    start_s: Mapped[float | None] = mapped_column(Float)
    end_s: Mapped[float | None] = mapped_column(Float)
    window: Mapped[int] = mapped_column(Integer)
    decay: Mapped[float] = mapped_column(Float)
    total_frames: Mapped[int | None] = mapped_column(Integer)
    summary: Mapped[dict | None] = mapped_column(JSON)
    prediction: Mapped[Prediction] = relationship()


class Frame(Base):
    """One sampled frame of a video run: the run's temporal facts (position, time, raw and remembered risk shares,
    remembered-risk levels, alignment). The frame itself is a Media (kind ``frame``, ``media_id``), and what the
    run predicted on it is that media's Prediction ``frame_prediction_id`` (0015)."""

    __tablename__ = "frame"
    __table_args__ = (UniqueConstraint("prediction_id", "position"),)
    id: Mapped[int] = mapped_column(primary_key=True)
    video_media_id: Mapped[int] = mapped_column(ForeignKey("media.id", ondelete="CASCADE"), index=True)
    prediction_id: Mapped[int] = mapped_column(ForeignKey("prediction.id", ondelete="CASCADE"), index=True)  # run
    media_id: Mapped[int] = mapped_column(  # the frame
        ForeignKey("media.id", ondelete="CASCADE", name="fk_frame_media_id"), index=True)
    frame_prediction_id: Mapped[int] = mapped_column(
        ForeignKey("prediction.id", ondelete="CASCADE", name="fk_frame_frame_prediction_id"), index=True)
    position: Mapped[int] = mapped_column(Integer)  # 0-based among the run's sampled frames
    index: Mapped[int] = mapped_column(Integer)  # frame index in the video
    t_s: Mapped[float] = mapped_column(Float)
    remembered_sha256: Mapped[str | None] = mapped_column(String(64))  # mask/<sha>.png of risk levels
    raw_shares: Mapped[list[float]] = mapped_column(JSON)
    raw_max: Mapped[int] = mapped_column(Integer)
    remembered_shares: Mapped[list[float] | None] = mapped_column(JSON)
    remembered_max: Mapped[int | None] = mapped_column(Integer)
    aligned: Mapped[bool | None] = mapped_column(Boolean)
    inliers: Mapped[int | None] = mapped_column(Integer)
    timings_ms: Mapped[dict | None] = mapped_column(JSON)
    created_at: Mapped[datetime] = mapped_column(DateTime, default=utcnow)
    media: Mapped[Media] = relationship(foreign_keys=[media_id])
    frame_prediction: Mapped[Prediction] = relationship(foreign_keys=[frame_prediction_id])

    # what the API shows of the frame's media and prediction (schemas.FramePublic)
    @property
    def width(self) -> int:
        return self.media.width

    @property
    def height(self) -> int:
        return self.media.height

    @property
    def preview_sizes(self) -> list[int]:
        return self.media.preview_sizes

    @property
    def class_shares(self) -> list[float] | None:
        return self.frame_prediction.class_shares


class Label(Base):
    """One saved version of a corrected mask (``mask/<sha>.png``, SDD ids, 255 = unlabelled) (0003).

    Its parent is the previous label of the media or, for the first, the prediction it corrects; versions
    count up per media (the unique pair is what makes a second save over the same parent a 409).
    """

    __tablename__ = "label"
    __table_args__ = (UniqueConstraint("media_id", "version"),)
    id: Mapped[int] = mapped_column(primary_key=True)
    media_id: Mapped[int] = mapped_column(ForeignKey("media.id", ondelete="CASCADE"), index=True)
    version: Mapped[int] = mapped_column(Integer)
    parent_label_id: Mapped[int | None] = mapped_column(ForeignKey("label.id"))
    prediction_id: Mapped[int | None] = mapped_column(ForeignKey("prediction.id", ondelete="SET NULL"))
    mask_sha256: Mapped[str] = mapped_column(String(64))
    author: Mapped[str] = mapped_column(String(64))
    created_at: Mapped[datetime] = mapped_column(DateTime, default=utcnow)
    changed_share: Mapped[float] = mapped_column(Float)  # share of pixels differing from the prediction
    labelled_share: Mapped[float] = mapped_column(Float)  # share of pixels != 255
    status: Mapped[str] = mapped_column(String(16), default="draft", index=True)
    submitted_at: Mapped[datetime | None] = mapped_column(DateTime)
    reviewer: Mapped[str | None] = mapped_column(String(64))
    reviewed_at: Mapped[datetime | None] = mapped_column(DateTime)
    review_comment: Mapped[str | None] = mapped_column(Text)
    # the reviewer checked every pixel (0018): the whole label is the record, not only the pixels it changed
    certified: Mapped[bool] = mapped_column(Boolean, default=False, server_default=false())
    media: Mapped[Media] = relationship()
    prediction: Mapped[Prediction | None] = relationship()


class ModelVersion(Base):
    """A registered segmentation model (ONNX file + card); exactly one may be active (0003)."""

    __tablename__ = "model_version"
    __table_args__ = (
        Index("ix_model_version_one_active", "is_active", unique=True, sqlite_where=text("is_active = 1"),
              postgresql_where=text("is_active")),
    )
    id: Mapped[int] = mapped_column(primary_key=True)
    name: Mapped[str] = mapped_column(String(200))
    version: Mapped[str] = mapped_column(String(100))
    sha256: Mapped[str] = mapped_column(String(64), unique=True)
    architecture: Mapped[str] = mapped_column(String(64))
    path: Mapped[str] = mapped_column(Text)  # the ONNX file (its card beside it)
    parent_id: Mapped[int | None] = mapped_column(ForeignKey("model_version.id"))
    source: Mapped[str] = mapped_column(String(16), default="file")  # file | retrain
    metrics: Mapped[dict | None] = mapped_column(JSON)  # retrain: before/after IoU, data used
    is_active: Mapped[bool] = mapped_column(Boolean, default=False)
    created_by: Mapped[str] = mapped_column(String(64), default="")
    created_at: Mapped[datetime] = mapped_column(DateTime, default=utcnow)
