"""Flights and uploads: /api/flights, /api/flights/{id}, /api/flights/{id}/media; re-processing a flight with the
active model: /api/flights/{id}/process."""

from __future__ import annotations

from typing import Annotated, Literal

from fastapi import APIRouter, Query, Response, status
from fastapi.responses import JSONResponse

from app.deps import CurrentUser, MediaUploadForm, SessionDep, StateDep, multipart_body
from app.routes.common import parse_options
from app.schemas import FlightCreate, FlightPublic, FlightUpdate, MediaPublic, UploadDuplicate, UploadRefused
from app.services import deletion, flights, media, processing, risk_tables, uploads
from app.services.errors import Invalid

router = APIRouter(prefix="/api/flights", tags=["flights"])


@router.post("", response_model=FlightPublic, status_code=status.HTTP_201_CREATED)
def create_flight(data: FlightCreate, session: SessionDep, user: CurrentUser) -> FlightPublic:
    return flights.public(session, flights.create(session, data, actor=user.username))


@router.get("", response_model=list[FlightPublic])
def list_flights(session: SessionDep) -> list[FlightPublic]:
    return flights.public_list(session)


@router.get("/{flight_id}", response_model=FlightPublic)
def get_flight(flight_id: int, session: SessionDep) -> FlightPublic:
    return flights.public(session, flights.get(session, flight_id))


@router.patch("/{flight_id}", response_model=FlightPublic)
def update_flight(flight_id: int, data: FlightUpdate, session: SessionDep, user: CurrentUser) -> FlightPublic:
    """Change a flight's fields (scale, camera, UA for the critical area, notes); audited with old and new."""
    flight = flights.update(session, flights.get(session, flight_id), data, actor=user.username)
    return flights.public(session, flight)


@router.delete("/{flight_id}")
def delete_flight(flight_id: int, session: SessionDep, user: CurrentUser) -> dict:
    """Delete a flight and all its media (audited; 409 while one of its jobs runs)."""
    return deletion.delete_flight(session, flights.get(session, flight_id), actor=user.username)


@router.post("/{flight_id}/process", status_code=status.HTTP_202_ACCEPTED,
             responses={409: {"description": "no model is installed"}})
def process_flight(flight_id: int, session: SessionDep, state: StateDep, user: CurrentUser) -> dict:
    """Re-process the flight's uploads with the active model: each image and video whose latest prediction that
    model did not make gets a new one (a video with its latest run's options; labels stay). Answers the media ids
    ``queued``, ``current`` (already by the active model) and ``busy`` (a job queued or running), and the
    ``jobs``."""
    seg = state.model.segmenter
    out = processing.reprocess_flight(session, state.storage, flights.get(session, flight_id),
                                      seg.card.sha256 if seg is not None else None, actor=user.username)
    return out


@router.get("/{flight_id}/media", response_model=list[MediaPublic])
def list_media(flight_id: int, session: SessionDep, state: StateDep, table: int | None = None,
               sort: media.SortKey = "uploaded",
               desc: bool = False, status: str | None = None,
               min_level: Annotated[int | None, Query(ge=0, le=5)] = None,
               label_status: Literal["none", "draft", "submitted", "accepted", "rejected"] | None = None,
               domain: Literal["inside", "outside", "unchecked"] | None = None,
               name: Annotated[str | None, Query(max_length=255, description="file name contains (any case)")] = None,
               ) -> list[MediaPublic]:
    """The gallery: filter by prediction status, max risk level present, label review state, validated-domain
    check and file name; sort by a key. Level shares are the map of record's, else under the shipped decision
    rule (``risk.rule`` says which)."""
    flight = flights.get(session, flight_id)
    return media.gallery(session, flight, risk_tables.resolve(session, table), sort, desc, status, min_level,
                         label_status, domain, name, storage=state.storage)


@router.post("/{flight_id}/media", response_model=list[MediaPublic | UploadDuplicate | UploadRefused],
             responses={207: {"description": "some files were refused"},
                        409: {"description": "every file is already in this flight (each item names its media)"},
                        422: {"description": "every file was refused"}},
             openapi_extra=multipart_body({
                 "files": {"type": "array", "items": {"type": "string", "format": "binary"}},
                 "video": {"type": "string", "description": 'videos: JSON sampling options, e.g. '
                                                           '{"rate_fps": 2, "window": 6}'}}, ["files"]))
def upload(flight_id: int, form: MediaUploadForm, state: StateDep, session: SessionDep, response: Response,
           user: CurrentUser):
    """Upload images and videos (multipart field ``files``); one item per file: a media, or {filename, error}.

    Files are read one at a time; one over the upload limit is refused by name and the others still go in. A
    georeferenced GeoTIFF over GROUNDRISK_ORTHO_MIN_PIXELS is an orthomosaic (kind ``ortho``: copied to the store
    from disk, never read whole, run window by window by an ``ortho`` job, shown through tiles)."""
    flight = flights.get(session, flight_id)
    files = form.files_named("files")
    if not files:
        raise Invalid("files: send at least one file (multipart field 'files')")
    options = parse_options(form.fields.get("video"))
    results = uploads.add_files(session, state.storage, state.settings, flight,
                                files, options, actor=user.username)
    table = risk_tables.resolve(session)
    items = [r if isinstance(r, UploadRefused) else media.public(r, table) for r in results]
    refused = [r for r in items if isinstance(r, UploadRefused)]
    if len(refused) == len(items):
        detail = "no file was stored: " + "; ".join(r.error for r in refused)
        duplicates = all(isinstance(r, UploadDuplicate) for r in refused)
        return JSONResponse({"detail": detail, "items": [r.model_dump() for r in refused]},
                            status_code=409 if duplicates else 422)
    response.status_code = 207 if refused else 200
    return items
