"""Flights on the map: each upload's georeference (stored at upload in ``media.georef``, recomputed with the
flight's current fields), the flight's operational volume (``flight.operational_volume``) and its GeoJSON / KML
export: footprints coloured by their highest risk level (the gallery's: the map of record, else the shipped
decision rule), landing zones as points, and the volume with the share of it the footprints cover.

Only photos with a footprint are drawn; the collection's ``properties`` count and name those without, and why,
and say what share of the volume was not seen.
"""

from __future__ import annotations

from sqlalchemy.orm import Session

from app import models
from app.geo.features import collection, footprint_feature, photo_zone_features
from app.geo.footprint import georeference
from app.geo.metadata import GeoTags, read_geotags
from app.geo.raster import raster_georef
from app.geo.volume import VolumeError, coverage, parse_volume
from app.maps.ground import media_scale
from app.maps.zones import make_params, media_zones
from app.models import utcnow
from app.services import audit, risk_tables
from app.services import media as media_service
from app.services.errors import Conflict, Invalid
from app.storage import Storage
from app.vocabulary import JobStatus

NO_GEOREF = "uploaded before georeferencing was stored"


def flight_fields(flight: models.Flight | None) -> dict:
    """The flight's fields that override a photo's tags (height above ground, focal length, sensor width)."""
    fields = {"altitude_agl_m": getattr(flight, "altitude_m", None),
              "focal_length_mm": getattr(flight, "focal_length_mm", None),
              "sensor_width_mm": getattr(flight, "sensor_width_mm", None)}
    return {k: v for k, v in fields.items() if v is not None}


def upload_georef(data: bytes, flight: models.Flight, width: int, height: int, mime: str = "") -> dict:
    """The georeference stored with a new upload (``media.georef``): a georeferenced TIFF's from its geotransform,
    else from the file's tags."""
    if mime == "image/tiff" and (raster := raster_georef(data)) is not None:
        return raster
    return georeference(read_geotags(data), flight_fields(flight), width, height)


def media_georef(media: models.Media) -> dict | None:
    """A media's georeference with its flight's current fields (None: uploaded before georefs were stored; a
    GeoTIFF's as stored: its geotransform does not depend on the flight)."""
    if not media.georef:
        return None
    if media.georef.get("kind") == "raster":
        return media.georef
    return georeference(GeoTags.from_dict(media.georef.get("tags")), flight_fields(media.flight), media.width,
                        media.height)


def no_footprint_why(georef: dict | None) -> str:
    """Why a media has no footprint (its :func:`media_georef` is None or has none)."""
    if georef is None:
        return NO_GEOREF
    return "; ".join(georef["notes"]) or "unknown: " + ", ".join(georef["unknown"])


def _zones(storage: Storage, media: models.Media, table: models.RiskTable, georef: dict) -> list[dict]:
    pred = media_service.latest_prediction(media)
    if pred is None or pred.status != JobStatus.DONE:
        return []
    scale = media_scale(media)
    try:
        found = media_zones(storage, media, risk_tables.as_table(table), make_params(scale=scale),
                            scale)["landing_zones"]
    except (Conflict, Invalid):
        return []
    return photo_zone_features(georef, media.width, media.height, found, media.filename, {"media_id": media.id})


def flight_collection(session: Session, storage: Storage, flight: models.Flight) -> dict:
    """The flight as a GeoJSON FeatureCollection (module docstring)."""
    table = risk_tables.default(session)
    listed = {m.id: m for m in media_service.gallery(session, flight, table, storage=storage)}
    features, zones, missing = [], [], []
    for row in media_service.uploads(session, flight.id):
        if row.kind != "image":
            continue
        georef = media_georef(row)
        if georef is None or georef["footprint"] is None:
            missing.append({"media_id": row.id, "filename": row.filename, "why": no_footprint_why(georef)})
            continue
        item = listed.get(row.id)
        risk = item.risk if item else None
        features.append(footprint_feature(georef["footprint"], {
            "media_id": row.id, "name": row.filename, "url": f"/media/{row.id}",
            "max_level": risk.max_level if risk else None, "level_shares": risk.level_shares if risk else None,
            "rule": risk.rule if risk else None, "gsd_cm": georef["gsd_cm"], "centre": georef["centre"],
            "yaw_deg": georef["values"]["yaw_deg"], "sources": georef["sources"], "notes": georef["notes"]}))
        zones += _zones(storage, row, table, georef)
    properties = {"flight_id": flight.id, "risk_table": {"id": table.id, "name": table.name, "version": table.version},
                  "drawn": len(features), "not_drawn": missing, "operational_volume": None}
    volume = flight.operational_volume
    if volume:
        cover = coverage(volume["geometry"], [f["geometry"] for f in features],
                         [tuple(z["geometry"]["coordinates"]) for z in zones])
        properties["operational_volume"] = {k: volume[k] for k in ("filename", "uploaded_by", "uploaded_at")} | {
            k: v for k, v in cover.items() if k != "not_seen"}
        features.append({"type": "Feature", "geometry": volume["geometry"], "properties": {
            "kind": "operational_volume", "name": volume["filename"], **properties["operational_volume"]}})
        if cover["not_seen"]:
            features.append({"type": "Feature", "geometry": cover["not_seen"], "properties": {
                "kind": "not_seen", "name": "not seen by the imagery",
                "area_m2": round(cover["area_m2"] - cover["covered_m2"], 1)}})
    return collection(f"flight {flight.id}: {flight.name}", features + zones, properties)


def set_volume(session: Session, flight: models.Flight, filename: str, data: bytes | None, actor: str) -> dict:
    """Store the operational volume in ``data`` (GeoJSON or KML) on ``flight`` (audited); Invalid says why not."""
    if data is None:
        raise Invalid(f"{filename}: larger than the upload limit")
    try:
        geometry = parse_volume(data)
    except VolumeError as exc:
        raise Invalid(f"{filename}: {exc}") from exc
    before = (flight.operational_volume or {}).get("filename")
    flight.operational_volume = {"geometry": geometry, "filename": filename, "uploaded_by": actor,
                                 "uploaded_at": utcnow().isoformat(timespec="seconds")}
    audit.record(session, actor=actor, action="flight.volume", object_type="flight", object_id=flight.id,
                 before=before, after=filename)
    session.commit()
    return flight.operational_volume


def clear_volume(session: Session, flight: models.Flight, actor: str) -> None:
    """Remove the flight's operational volume (audited); a flight without one is left as it is."""
    if flight.operational_volume is None:
        return
    before = flight.operational_volume.get("filename")
    flight.operational_volume = None
    audit.record(session, actor=actor, action="flight.volume.delete", object_type="flight", object_id=flight.id,
                 before=before)
    session.commit()
