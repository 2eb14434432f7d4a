"""Flights on the map: each upload's georeference (stored at upload in ``media.georef``, recomputed with the
flight's current fields), the flight's operational volume (``flight.operational_volume``) and its GeoJSON / KML
export: footprints coloured by their highest risk level (the gallery's: the map of record, else the shipped
decision rule; with the validated-domain check of its latest prediction), landing zones as points, the probable
people and vehicles of each map of record (an orthomosaic's: its run's) as points with their expected counts
(:mod:`app.geo.objects`), and the volume with the share of it the footprints cover.

Only photos with a footprint are drawn; the collection's ``properties`` count and name those without, and why,
and say what share of the volume was not seen.
"""

from __future__ import annotations

import zipfile
from functools import lru_cache

import cv2
import numpy as np
from sqlalchemy.orm import Session

from app import models
from app.geo.features import collection, footprint_feature, object_features, photo_zone_features
from app.geo.footprint import georeference, pixel_to_wgs84
from app.geo.metadata import GeoTags, read_geotags
from app.geo.objects import NOT_ASSESSABLE, probable_objects
from app.geo.raster import raster_georef
from app.geo.volume import VolumeError, coverage, parse_volume
from app.maps import layers
from app.maps.ground import media_scale
from app.maps.zones import make_params, media_zones
from app.models import utcnow
from app.risk.buffers import NONE as NO_BUFFERS
from app.risk.buffers import SafetyBuffers
from app.risk.decision import default_rule
from app.risk.density import record_person_prob
from app.risk.tables import RiskTable
from app.risk.taxonomy import PERSON_CLASS_ID
from app.services import audit, orthomosaics, risk_tables
from app.services import labels as label_service
from app.services import media as media_service
from app.services.errors import Conflict, Invalid
from app.storage import Storage
from app.vocabulary import JobStatus, MediaKind

NO_GEOREF = "uploaded before georeferencing was stored"
CERTIFIED_COUNT = "a person region of a certified label: one person, as the report counts them"
MAP_ERRORS = (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile, cv2.error, Conflict)
"""What reading a stored map can raise (a missing or damaged file)."""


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


def _zones(storage: Storage, media: models.Media, table: RiskTable, georef: dict) -> list[dict]:
    pred = media_service.latest_prediction(media)
    if pred is None or pred.status != JobStatus.DONE:
        return []
    scale = media_scale(media)
    try:
        found = media_zones(storage, media, table, make_params(scale=scale), scale)["landing_zones"]
    except (Conflict, Invalid):
        return []
    return photo_zone_features(georef, media.width, media.height, found, media.filename, {"media_id": media.id})


def record_levels(storage: Storage, media: models.Media, table: RiskTable, buffers: SafetyBuffers,
                  label: models.Label | None) -> np.ndarray:
    """The drawn levels of a media's map of record (``label``, filled in by the prediction, else the prediction)
    at full resolution under the shipped rule and ``buffers``: the viewer's risk layer. Conflict without a
    finished prediction."""
    key = layers.layer_key(media, media_service.latest_prediction(media), table, "risk-data", None, default_rule(),
                           buffers, label)
    ids, fixed = layers.record_ids(storage, key)
    return layers.key_levels(storage, key, ids, fixed)


def _objects(storage: Storage, media: models.Media, table: RiskTable, georef: dict,
             label: models.Label | None) -> list[dict]:
    """The probable people and vehicles of a media's map of record (before buffers) as points in its footprint,
    with expected counts from its P(person) (a partial label's changed pixels as labelled); a certified label's
    person regions count one each; outside the validated domain: no counts, "not assessable here"."""
    pred = media_service.latest_prediction(media)
    key = layers.layer_key(media, pred, table, "risk-data", None, default_rule(), NO_BUFFERS, label)
    no_count = CERTIFIED_COUNT if label is not None and label.certified else \
        NOT_ASSESSABLE if (pred.domain or {}).get("in_domain") is False else None
    found = [dict(o) for o in _key_objects(storage, key, no_count, georef["gsd_cm"] / 100)]
    props = {"media_id": media.id, "url": f"/media/{media.id}",
             "map": "accepted label" if label is not None else "prediction"}
    return object_features(lambda c, r: pixel_to_wgs84(georef, media.width, media.height, c, r), found,
                           media.filename, props)


@lru_cache(maxsize=256)
def _key_objects(storage: Storage, key: layers.LayerKey, no_count: str | None, metres_per_pixel: float
                 ) -> tuple[dict, ...]:
    """:func:`app.geo.objects.probable_objects` of one map of record (its layer key: all immutable content, so the
    flight map's repeated exports draw each map once per process)."""
    ids, fixed = layers.record_ids(storage, key)
    levels = layers.key_levels(storage, key, ids, fixed)
    probs = layers.decode_probs(storage.read("probs", key.probs_sha)) if key.probs_sha else None
    person = None
    if probs is not None and no_count is None:
        person = probs[PERSON_CLASS_ID]
        if fixed is not None:
            person = record_person_prob(person, fixed, ids == PERSON_CLASS_ID)
    return tuple(probable_objects(ids, levels, key.table.levels, metres_per_pixel, probs, person, no_count))


def flight_collection(session: Session, storage: Storage, flight: models.Flight) -> dict:
    """The flight as a GeoJSON FeatureCollection (module docstring)."""
    table = risk_tables.resolve(session)
    listed = {m.id: m for m in media_service.gallery(session, flight, table, storage=storage)}
    records = {lab.media_id: lab for lab in label_service.accepted(session, flight.id)}
    features, zones, objects, missing, unlisted = [], [], [], [], []
    for row in media_service.uploads(session, flight.id):
        if row.kind not in (MediaKind.IMAGE, MediaKind.ORTHO):
            continue
        georef = media_georef(row)
        if georef is None or georef["footprint"] is None:
            missing.append({"media_id": row.id, "filename": row.filename, "why": no_footprint_why(georef)})
            continue
        item = listed.get(row.id)
        risk = item.risk if item else None
        domain = item.prediction.domain if item and item.prediction else None
        features.append(footprint_feature(georef["footprint"], {
            "media_id": row.id, "name": row.filename, "url": f"/media/{row.id}", "media_kind": row.kind,
            "max_level": risk.max_level if risk else None, "level_shares": risk.level_shares if risk else None,
            "rule": risk.rule if risk else None, "gsd_cm": georef["gsd_cm"], "centre": georef["centre"],
            "yaw_deg": georef["values"]["yaw_deg"], "sources": georef["sources"], "notes": georef["notes"],
            "domain": {k: domain.get(k) for k in ("in_domain", "summary")} if domain else None}))
        if row.kind == MediaKind.ORTHO:  # its run's zones and objects (its maps are COGs)
            zones += orthomosaics.zone_features(row)
            objects += orthomosaics.object_features(row, georef)
            continue
        zones += _zones(storage, row, table, georef)
        if risk is None or item.prediction is None or item.prediction.status != JobStatus.DONE:
            continue
        try:
            objects += _objects(storage, row, table, georef, records.get(row.id))
        except MAP_ERRORS as exc:
            unlisted.append({"media_id": row.id, "filename": row.filename, "why": f"map unreadable: {exc}"})
    properties = {"flight_id": flight.id, "risk_table": {"id": table.id, "name": table.name, "version": table.version},
                  "drawn": len(features), "not_drawn": missing, "operational_volume": None,
                  "probable_objects": {"listed": len(objects), "not_listed": unlisted, "rule": default_rule().short(),
                                       "method": "one point per probable component of a person, car or bicycle "
                                                 "on the map of record before safety buffers (docs/geo.md)"}}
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
    return collection(f"flight {flight.id}: {flight.name}", features + zones + objects, properties)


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
