"""Flights: create, update, list (with counts of uploaded media and their statuses and the UA's critical area),
load."""

from __future__ import annotations

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from app import models
from app.risk.critical_area import CriticalAreaError, UaSpec, critical_area
from app.schemas import FlightCreate, FlightPublic, FlightUpdate
from app.services import audit
from app.services.errors import Invalid, NotFound
from app.services.media import LISTED


def create(session: Session, data: FlightCreate, *, actor: str = "system") -> models.Flight:
    flight = models.Flight(**data.model_dump())
    session.add(flight)
    session.flush()
    audit.record(session, actor=actor, action="flight.create", object_type="flight", object_id=flight.id)
    session.commit()
    return flight


def update(session: Session, flight: models.Flight, data: FlightUpdate, *, actor: str = "system") -> models.Flight:
    """Set the fields ``data`` gives (audited with the old and new values); Invalid for an empty name."""
    changes = data.model_dump(exclude_unset=True)
    if "name" in changes and changes["name"] is None:
        raise Invalid("a flight's name cannot be removed")
    before = {k: getattr(flight, k) for k in changes}
    for key, value in changes.items():
        setattr(flight, key, value)
    audit.record(session, actor=actor, action="flight.update", object_type="flight", object_id=flight.id,
                 detail={"before": before, "after": changes})
    session.commit()
    return flight


def ua_critical_area(flight: models.Flight) -> dict | None:
    """The critical area of the flight's UA (:func:`app.risk.critical_area.critical_area`), None until its
    dimension, speed and mass are all given."""
    values = (flight.ua_dimension_m, flight.ua_speed_ms, flight.ua_mass_kg)
    if any(v is None for v in values):
        return None
    try:
        return critical_area(UaSpec(*values))
    except CriticalAreaError as exc:  # stored before a limit changed: say so instead of failing the page
        return {"error": str(exc)}


def get(session: Session, flight_id: int) -> models.Flight:
    flight = session.get(models.Flight, flight_id)
    if flight is None:
        raise NotFound(f"flight {flight_id} not found")
    return flight


def _status_counts(session: Session) -> dict[int, dict[str, int]]:
    """flight id -> {status of each media's latest prediction: count}."""
    latest = (select(func.max(models.Prediction.id)).group_by(models.Prediction.media_id)).scalar_subquery()
    rows = session.execute(
        select(models.Media.flight_id, models.Prediction.status, func.count())
        .join(models.Prediction, models.Prediction.media_id == models.Media.id)
        .where(models.Prediction.id.in_(latest), LISTED)
        .group_by(models.Media.flight_id, models.Prediction.status)
    )
    out: dict[int, dict[str, int]] = {}
    for flight_id, status, n in rows:
        out.setdefault(flight_id, {})[status] = n
    return out


def public_list(session: Session) -> list[FlightPublic]:
    counts = dict(session.execute(select(models.Media.flight_id, func.count()).where(LISTED)
                                  .group_by(models.Media.flight_id)).all())
    statuses = _status_counts(session)
    flights = session.scalars(select(models.Flight).order_by(models.Flight.id.desc()))
    return [FlightPublic.model_validate(f).model_copy(update={"media_count": counts.get(f.id, 0),
                                                               "status_counts": statuses.get(f.id, {}),
                                                               "critical_area": ua_critical_area(f)})
            for f in flights]


def public(session: Session, flight: models.Flight) -> FlightPublic:
    return next(f for f in public_list(session) if f.id == flight.id)
