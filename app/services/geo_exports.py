"""A flight's risk GeoTIFF mosaic (``GET /api/flights/{id}/export.tif``): each analysed photo's risk map as the
viewer draws it (the map of record under the shipped rule with the default safety buffers) warped onto one
metric grid by :class:`app.geo.mosaic.Mosaic` (UTM of the flight's centre, the worst level where footprints
overlap, 255 where no photo looked), written as a Cloud-Optimized GeoTIFF with the risk palette.

The GeoTIFF's metadata says what it holds: the grid's resolution and whether it was coarsened to fit, the rule,
buffers and risk table, the media drawn and those left out and why.
"""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

from sqlalchemy.orm import Session

from app import models
from app.geo.mosaic import MAX_MOSAIC_PX, Mosaic, MosaicError
from app.risk.buffers import DEFAULT as DEFAULT_BUFFERS
from app.risk.decision import default_rule
from app.services import labels as label_service
from app.services import media as media_service
from app.services import risk_tables
from app.services.errors import Conflict, Invalid
from app.services.geo import MAP_ERRORS, media_georef, no_footprint_why, record_levels
from app.storage import Storage
from app.vocabulary import JobStatus


def flight_mosaic(session: Session, storage: Storage, flight: models.Flight, resolution_m: float | None = None,
                  max_px: int = MAX_MOSAIC_PX) -> bytes:
    """The COG bytes of the flight's risk mosaic (module docstring). Conflict when no photo has both a footprint
    and a finished prediction; Invalid when the grid at ``resolution_m`` would exceed ``max_px`` cells."""
    table = risk_tables.resolve(session)
    records = {lab.media_id: lab for lab in label_service.accepted(session, flight.id)}
    drawn, left_out = [], []
    for row in media_service.uploads(session, flight.id):
        if row.kind != "image":
            continue
        georef = media_georef(row)
        pred = media_service.latest_prediction(row)
        if georef is None or georef["footprint"] is None:
            left_out.append({"media_id": row.id, "filename": row.filename, "why": no_footprint_why(georef)})
        elif pred is None or pred.status != JobStatus.DONE:
            left_out.append({"media_id": row.id, "filename": row.filename,
                             "why": f"no finished prediction ({pred.status if pred else 'none'})"})
        else:
            drawn.append((row, georef))
    if not drawn:
        raise Conflict(f"flight {flight.id}: no photo with a footprint and a finished prediction to make a mosaic of")
    try:
        mosaic = Mosaic([g["footprint_metric"] for _, g in drawn], [g["gsd_cm"] / 100 for _, g in drawn],
                        resolution_m, max_px)
    except MosaicError as exc:
        raise Invalid(f"flight {flight.id}: {exc}") from exc
    painted = []
    for row, georef in drawn:
        try:
            levels = record_levels(storage, row, table, DEFAULT_BUFFERS, records.get(row.id))
        except MAP_ERRORS as exc:
            left_out.append({"media_id": row.id, "filename": row.filename, "why": f"map unreadable: {exc}"})
            continue
        mosaic.paint(levels, georef["footprint_metric"])
        painted.append(row.id)
    tags = {"GROUNDRISK_FLIGHT": str(flight.id), "GROUNDRISK_RESOLUTION_M": f"{mosaic.resolution_m:g}",
            "GROUNDRISK_COARSENED": "yes: the finest GSD's grid was over the size limit" if mosaic.coarsened else "no",
            "GROUNDRISK_RULE": default_rule().short(), "GROUNDRISK_BUFFERS": DEFAULT_BUFFERS.name,
            "GROUNDRISK_RISK_TABLE": f"{table.name} v{table.version}",
            "GROUNDRISK_OVERLAP": "the worst level where photos overlap (uncertain L counts as L, below a probable L)",
            "GROUNDRISK_MEDIA": json.dumps(painted), "GROUNDRISK_LEFT_OUT": json.dumps(left_out)}
    with tempfile.TemporaryDirectory(prefix="groundrisk-mosaic-") as tmp:
        path = Path(tmp) / "mosaic.tif"
        mosaic.write(path, tags)
        return path.read_bytes()
