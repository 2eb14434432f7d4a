"""ORM tables: Flight, Media, Prediction, RiskTable (immutable versions), Job.

Files (images, previews, masks, confidence maps) live under the data dir and are referenced by their
sha256 names; rows hold metadata and provenance only.
"""

from __future__ import annotations

from datetime import UTC, datetime

from sqlalchemy import JSON, Boolean, DateTime, Float, ForeignKey, Index, Integer, String, Text, UniqueConstraint, text
from sqlalchemy.orm import Mapped, mapped_column, relationship

from app.db import Base

STATUSES = ("queued", "running", "done", "failed")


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
    notes: Mapped[str] = mapped_column(Text, default="")
    created_at: Mapped[datetime] = mapped_column(DateTime, default=utcnow)
    media: Mapped[list[Media]] = relationship(back_populates="flight", order_by="Media.id")


class Media(Base):
    """One uploaded image (``kind`` leaves room for video); its file is ``images/<sha256>``."""

    __tablename__ = "media"
    id: Mapped[int] = mapped_column(primary_key=True)
    flight_id: Mapped[int] = mapped_column(ForeignKey("flight.id", ondelete="CASCADE"), index=True)
    kind: Mapped[str] = mapped_column(String(16), default="image")
    filename: Mapped[str] = mapped_column(String(255))
    mime: Mapped[str] = mapped_column(String(64))
    width: Mapped[int] = mapped_column(Integer)
    height: Mapped[int] = mapped_column(Integer)
    size_bytes: Mapped[int] = mapped_column(Integer)
    sha256: Mapped[str] = mapped_column(String(64), index=True)
    preview_sizes: Mapped[list[int]] = mapped_column(JSON, default=list)
    altitude_m: Mapped[float | None] = mapped_column(Float)
    camera: Mapped[str | None] = mapped_column(String(200))
    focal_length_mm: Mapped[float | None] = mapped_column(Float)
    taken_at: Mapped[str | None] = mapped_column(String(32))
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
    mask_sha256: Mapped[str | None] = mapped_column(String(64))
    confidence_sha256: Mapped[str | None] = mapped_column(String(64))
    class_shares: Mapped[list[float] | None] = mapped_column(JSON)
    timings_ms: Mapped[dict | None] = mapped_column(JSON)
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
    """A unit of background work (``kind`` 'predict'), with progress and the error that stopped it."""

    __tablename__ = "job"
    id: Mapped[int] = mapped_column(primary_key=True)
    kind: Mapped[str] = mapped_column(String(32), default="predict")
    status: Mapped[str] = mapped_column(String(16), default="queued", index=True)
    progress: Mapped[float] = mapped_column(Float, default=0.0)
    stage: Mapped[str] = mapped_column(String(64), default="")
    error: Mapped[str | None] = mapped_column(Text)
    attempts: Mapped[int] = mapped_column(Integer, default=0)
    media_id: Mapped[int] = mapped_column(ForeignKey("media.id", ondelete="CASCADE"), index=True)
    prediction_id: Mapped[int] = mapped_column(ForeignKey("prediction.id", ondelete="CASCADE"))
    created_at: Mapped[datetime] = mapped_column(DateTime, default=utcnow)
    started_at: Mapped[datetime | None] = mapped_column(DateTime)
    finished_at: Mapped[datetime | None] = mapped_column(DateTime)
    media: Mapped[Media] = relationship()
    prediction: Mapped[Prediction] = relationship(back_populates="job")
