"""Pydantic request and response models of the JSON API (Create = request body, Public = response)."""

from __future__ import annotations

from datetime import datetime
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, StrictInt

Status = Literal["queued", "running", "done", "failed"]


class _Out(BaseModel):
    model_config = ConfigDict(from_attributes=True)


class FlightCreate(BaseModel):
    model_config = ConfigDict(extra="forbid", str_strip_whitespace=True)
    name: str = Field(min_length=1, max_length=200)
    altitude_m: float | None = Field(default=None, ge=0, le=10_000)
    camera: str | None = Field(default=None, max_length=200)
    notes: str = Field(default="", max_length=5000)


class FlightPublic(_Out):
    id: int
    name: str
    altitude_m: float | None
    camera: str | None
    notes: str
    created_at: datetime
    media_count: int = 0
    status_counts: dict[str, int] = {}


class JobPublic(_Out):
    id: int
    kind: str
    status: Status
    progress: float
    stage: str
    error: str | None
    attempts: int
    media_id: int
    prediction_id: int
    created_at: datetime
    started_at: datetime | None
    finished_at: datetime | None


class PredictionPublic(_Out):
    id: int
    status: Status
    model_name: str | None
    model_version: str | None
    model_sha256: str | None
    class_shares: list[float] | None
    timings_ms: dict | None
    error: str | None
    created_at: datetime
    finished_at: datetime | None
    job: JobPublic | None = None


class RiskSummary(BaseModel):
    """Level shares of a done prediction under one risk table version."""

    table_id: int
    level_shares: list[float]
    max_level: int | None
    person_share: float


class MediaPublic(_Out):
    id: int
    flight_id: int
    kind: str
    filename: str
    mime: str
    width: int
    height: int
    size_bytes: int
    sha256: str
    preview_sizes: list[int]
    altitude_m: float | None
    camera: str | None
    focal_length_mm: float | None
    taken_at: str | None
    created_at: datetime
    prediction: PredictionPublic | None = None
    risk: RiskSummary | None = None
    prev_id: int | None = None
    next_id: int | None = None


class UploadRefused(BaseModel):
    """A file of an upload that was not stored, and why."""

    filename: str
    error: str


class RiskEntry(BaseModel):
    model_config = ConfigDict(extra="ignore")
    class_id: StrictInt
    name: str | None = None
    level: StrictInt


class RiskTableCreate(BaseModel):
    """A new version of the table ``name``; an exported table's extra keys (id, version...) are ignored."""

    model_config = ConfigDict(extra="ignore", str_strip_whitespace=True)
    name: str = Field(min_length=1, max_length=100)
    note: str = Field(default="", max_length=2000)
    author: str = Field(default="", max_length=100)
    entries: list[RiskEntry] = Field(max_length=1000)


class LevelChange(BaseModel):
    class_id: int
    name: str
    old: int
    new: int


class RiskTablePublic(_Out):
    id: int
    name: str
    version: int
    note: str
    author: str
    created_at: datetime
    is_default: bool
    entries: list[RiskEntry]
    previous_id: int | None = None
    diff: list[LevelChange] = []


class Health(BaseModel):
    ok: bool
    model: dict | None
    model_status: str
    version: str
