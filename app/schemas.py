"""Pydantic request and response models of the JSON API (Create = request body, Public = response)."""

from __future__ import annotations

from datetime import datetime
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, StrictInt

from app.risk.critical_area import LIMITS as UA_LIMITS
from app.vocabulary import JobStatus, LabelStatus, Role

Status = JobStatus  # cancelling / cancelled: cancellable kinds (video, retrain)


class _Out(BaseModel):
    model_config = ConfigDict(from_attributes=True)


class FlightCreate(BaseModel):
    model_config = ConfigDict(extra="forbid", str_strip_whitespace=True)
    name: str = Field(min_length=1, max_length=200)
    altitude_m: float | None = Field(default=None, ge=0, le=10_000)
    camera: str | None = Field(default=None, max_length=200)
    sensor_width_mm: float | None = Field(default=None, gt=0, le=100)
    focal_length_mm: float | None = Field(default=None, gt=0, le=2000)
    ua_dimension_m: float | None = Field(default=None, ge=UA_LIMITS["dimension_m"][0], le=UA_LIMITS["dimension_m"][1],
                                         description="UA characteristic dimension (wingspan, rotor diameter)")
    ua_speed_ms: float | None = Field(default=None, ge=UA_LIMITS["speed_ms"][0], le=UA_LIMITS["speed_ms"][1],
                                      description="UA maximum speed, m/s")
    ua_mass_kg: float | None = Field(default=None, ge=UA_LIMITS["mass_kg"][0], le=UA_LIMITS["mass_kg"][1],
                                     description="UA take-off mass, kg")
    notes: str = Field(default="", max_length=5000)


class FlightUpdate(BaseModel):
    """PATCH /api/flights/{id}: the fields given are set (null clears one); the name cannot be emptied."""

    model_config = ConfigDict(extra="forbid", str_strip_whitespace=True)
    name: str | None = Field(default=None, min_length=1, max_length=200)
    altitude_m: float | None = FlightCreate.model_fields["altitude_m"]
    camera: str | None = FlightCreate.model_fields["camera"]
    sensor_width_mm: float | None = FlightCreate.model_fields["sensor_width_mm"]
    focal_length_mm: float | None = FlightCreate.model_fields["focal_length_mm"]
    ua_dimension_m: float | None = FlightCreate.model_fields["ua_dimension_m"]
    ua_speed_ms: float | None = FlightCreate.model_fields["ua_speed_ms"]
    ua_mass_kg: float | None = FlightCreate.model_fields["ua_mass_kg"]
    notes: str | None = Field(default=None, max_length=5000)


class FlightPublic(_Out):
    id: int
    name: str
    altitude_m: float | None
    camera: str | None
    sensor_width_mm: float | None = None
    focal_length_mm: float | None = None
    ua_dimension_m: float | None = None
    ua_speed_ms: float | None = None
    ua_mass_kg: float | None = None
    critical_area: dict | None = Field(default=None, description="JARUS Annex F critical area of the UA "
                                       "(app.risk.critical_area), when its dimension, speed and mass are given")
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
    media_id: int | None  # None: a job of no media (kind 'retrain')
    prediction_id: int | None
    params: dict | None = Field(default=None, description="the job's options and who asked (retrain: epochs, "
                                "max_minutes, flight, actor)")
    result: dict | None = Field(default=None, description="what it made (retrain: model_version, metrics summary)")
    created_at: datetime
    started_at: datetime | None
    finished_at: datetime | None
    queue_position: int | None = Field(default=None, description="queued: how many jobs its lane runs first")


class PredictionPublic(_Out):
    id: int
    status: Status
    model_name: str | None
    model_version: str | None
    model_sha256: str | None
    model_version_id: int | None = None  # the model_version row (issue 6)
    class_shares: list[float] | None
    timings_ms: dict | None
    scale: dict | None = None  # the scale plan it ran with: status known/unknown/fixed, gsd_cm, working_scale, tiles
    domain: dict | None = None  # validated-domain check: in_domain, score, threshold, reasons, summary
    error: str | None
    created_at: datetime
    finished_at: datetime | None
    job: JobPublic | None = None


class PredictionBrief(_Out):
    """One prediction of a media in its history (issue 38): which model made it, and which label versions
    corrected it."""

    id: int
    status: Status
    model_name: str | None
    model_version: str | None
    model_version_id: int | None = None
    created_at: datetime
    finished_at: datetime | None
    label_versions: list[int] = Field(default_factory=list)  # the labels whose parent is this prediction


class RiskSummary(BaseModel):
    """Level shares of a done prediction under one risk table version."""

    table_id: int
    level_shares: list[float]  # probable levels 0..5 (uncertain pixels in none: they sum to 1 - uncertain_share)
    max_level: int | None  # the highest level present, uncertain pixels at the level they are treated as
    person_share: float  # the people class share of the map's classes (not the level-5 share)
    uncertain_share: float = 0.0  # uncertain pixels (the rule would raise them): app/risk/decision.py
    uncertain_shares: list[float] = Field(default_factory=lambda: [0.0] * 6)  # by the level they are treated as
    rule: str = "argmax"  # the decision rule the level shares are under (its label)
    rule_name: str = ""  # that rule in short for listings (``conservative v2``; an argmax stand-in's own words)
    buffers: dict | None = None  # the safety buffers they are under (app.risk.buffers: radii, summary)
    record: dict | None = None  # the map they count: the prediction, or an accepted label (labels.provenance)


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
    video: dict | None = None  # kind 'video': container, codec, fps, frame_count, duration_s; kind 'frame': only
    # ``propagated`` (where its newest label was carried from, app.services.video.frames)
    video_media_id: int | None = None  # kind 'frame': the video it was sampled from
    frame_index: int | None = None  # kind 'frame': its index in the video
    frame: dict | None = Field(default=None, description="kind 'frame', one media's detail: video_media_id, "
                               "video_filename, index, t_s and the newest run that sampled it (prediction_id, "
                               "frame_id, position)")
    created_at: datetime
    prediction: PredictionPublic | None = None
    risk: RiskSummary | None = None  # gallery: the map of record's, else under the shipped rule from the stored
    # probabilities (its resolution), else argmax; elsewhere argmax from the class shares (``rule`` says which)
    risk_rule: RiskSummary | None = None  # from the stored map under a decision rule (one media's detail)
    review: dict | None = None  # review priority: score, its parts and regions (app.maps.layers.review_priority)
    prev_id: int | None = None
    next_id: int | None = None
    label_status: str | None = None  # the newest label version's review state (issue 6); None: no label
    label_version: int | None = None
    history: list[PredictionBrief] | None = None  # one media's detail: every prediction, oldest first (issue 38)
    assignee: str | None = None  # the labeller it is assigned to (the annotator's inbox, issue 38)


class UploadRefused(BaseModel):
    """A file of an upload that was not stored, and why."""

    filename: str
    error: str


class UploadDuplicate(UploadRefused):
    """A file refused because the flight already holds the same bytes (sha256): ``media_id`` is that media."""

    media_id: int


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
    workers: dict | None = None  # the embedded worker's lanes ({"ok", "lanes": [{name, alive, restarts, ...}]})


class VideoOptions(BaseModel):
    """How a video is analysed: sampled frames per second (None: every frame), time range, risk memory."""

    model_config = ConfigDict(extra="forbid")
    rate_fps: float | None = Field(default=2.0, gt=0, le=240)
    start_s: float | None = Field(default=None, ge=0)
    end_s: float | None = Field(default=None, gt=0)
    window: int = Field(default=6, ge=0, le=100, description="past frames the risk memory keeps (0: none)")
    decay: float = Field(default=0.0, ge=0, le=5, description="levels a remembered value loses per frame of age")
    table: int | None = Field(default=None, description="risk table version (default: the default table)")


class FramePublic(_Out):
    """One sampled frame of a video run: the run's temporal facts. The frame is the media ``media_id`` (kind
    ``frame``): its image, layers (``remembered`` too), data and labels are served under /api/media/{media_id}/...,
    and ``frame_prediction_id`` is this run's prediction of it."""

    id: int
    media_id: int
    video_media_id: int
    prediction_id: int
    frame_prediction_id: int
    position: int
    index: int
    t_s: float
    width: int
    height: int
    preview_sizes: list[int]
    class_shares: list[float]
    raw_shares: list[float]
    raw_max: int
    remembered_shares: list[float] | None
    remembered_max: int | None
    aligned: bool | None
    inliers: int | None
    timings_ms: dict | None


class VideoRunPublic(_Out):
    prediction_id: int
    risk_table_id: int
    rate_fps: float | None
    start_s: float | None
    end_s: float | None
    window: int
    decay: float
    total_frames: int | None


class UserPublic(_Out):
    id: int
    username: str
    role: str
    disabled: bool
    created_at: datetime


class UserCreate(BaseModel):
    model_config = ConfigDict(extra="forbid")
    username: str = Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.-]+$")
    role: Role
    password: str = Field(min_length=8, max_length=1000)


class TokenCreate(BaseModel):
    model_config = ConfigDict(extra="forbid")
    name: str = Field(default="", max_length=100)
    expires_days: int = Field(default=90, ge=1, le=365, description="lifetime; a token made from a browser "
                              "session also ends with that session (its expiry or logout)")


class TokenCreated(BaseModel):
    token: str = Field(description="send as 'Authorization: Bearer TOKEN'; shown only once")
    name: str
    expires_at: datetime


class TokenPublic(_Out):
    """A token without its secret: whose, when made, until when, whether revoked."""

    id: int
    name: str
    username: str
    created_at: datetime
    expires_at: datetime | None
    revoked_at: datetime | None
    from_session: bool
    active: bool


class AuditEventPublic(_Out):
    id: int
    at: datetime
    actor: str
    action: str
    object_type: str
    object_id: str
    before: str | None
    after: str | None
    detail: dict | None = None


class LabelPublic(_Out):
    """One saved correction (issue 6): lineage, author, share changed from the prediction, review state."""

    id: int
    media_id: int
    version: int
    parent_label_id: int | None
    prediction_id: int | None
    mask_sha256: str
    author: str
    created_at: datetime
    changed_share: float
    labelled_share: float
    status: LabelStatus
    submitted_at: datetime | None
    reviewer: str | None
    reviewed_at: datetime | None
    review_comment: str | None
    certified: bool = False


class ReviewCreate(BaseModel):
    model_config = ConfigDict(extra="forbid", str_strip_whitespace=True)
    decision: Literal["accept", "reject"]
    comment: str = Field(default="", max_length=5000)
    certify: bool = False  # with accept: every pixel was checked, the whole label is the map of record


class ModelVersionPublic(_Out):
    id: int
    name: str
    version: str
    sha256: str
    architecture: str
    parent_id: int | None
    source: str
    metrics: dict | None
    is_active: bool
    created_by: str
    created_at: datetime
    card: dict | None = None  # GET /api/models: its card's validation figures (model_versions.card_figures)


class GrabCutRequest(BaseModel):
    """A box (and optional scribbles) in image pixels of the media (full resolution)."""

    box: list[float] = Field(description="[x0, y0, x1, y1], x1/y1 exclusive, inside the image")
    fg: list[list[float]] = Field(default=[], description="[[x, y], ...] certainly the object (inside the box)")
    bg: list[list[float]] = Field(default=[], description="[[x, y], ...] certainly not the object")


class ReviewInboxItem(BaseModel):
    """A submitted label awaiting review (issue 18): the review inbox's row; ``frame`` for a video frame."""

    label_id: int
    version: int
    media_id: int
    kind: str
    filename: str
    taken_at: str | None
    frame: dict | None = Field(description="video_media_id, video_filename, index, t_s of a video frame")
    flight_id: int
    flight_name: str
    author: str
    submitted_at: datetime | None
    changed_share: float
    width: int
    height: int
    url: str = Field(description="the viewer on the media, comparing the label with the prediction")
