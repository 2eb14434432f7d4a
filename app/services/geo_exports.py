"""A flight's risk GeoTIFF mosaic (``GET /api/flights/{id}/export.tif``): each analysed photo's risk map as the
viewer draws it (the map of record under the shipped rule with the default safety buffers) and each orthomosaic's
latest finished run's risk COG (read at the overview level nearest the grid's cells from the fine side,
:meth:`app.geo.mosaic.Mosaic.paint_raster`) warped onto one metric grid by :class:`app.geo.mosaic.Mosaic` (UTM of
the flight's centre, the worst level where footprints overlap and within a cell that covers several finer pixels,
255 where nothing looked), written as a Cloud-Optimized GeoTIFF with the risk palette.

The GeoTIFF's metadata says what it holds: the grid's resolution and whether it was coarsened to fit, the rule,
buffers and risk table, the media drawn and those left out and why, and which level of each orthomosaic's COG
was read.
"""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

import rasterio.errors
from sqlalchemy.orm import Session

from app import models
from app.geo.mosaic import MAX_MOSAIC_PX, Mosaic, MosaicError
from app.risk.buffers import DEFAULT as DEFAULT_BUFFERS
from app.risk.decision import default_rule
from app.services import labels as label_service
from app.services import media as media_service
from app.services import orthomosaics, risk_tables
from app.services.errors import Conflict, Invalid
from app.services.geo import MAP_ERRORS, media_georef, no_footprint_why, record_levels
from app.storage import Storage
from app.vocabulary import JobStatus, MediaKind


def flight_mosaic(session: Session, storage: Storage, flight: models.Flight, resolution_m: float | None = None,
                  max_px: int = MAX_MOSAIC_PX) -> bytes:
    """The COG bytes of the flight's risk mosaic (module docstring). Conflict when no photo or orthomosaic has
    both a footprint and a finished prediction; Invalid when the grid at ``resolution_m`` would exceed ``max_px``
    cells."""
    table = risk_tables.resolve(session)
    records = {lab.media_id: lab for lab in label_service.accepted(session, flight.id)}
    drawn, left_out = [], []
    for row in media_service.uploads(session, flight.id):
        if row.kind not in (MediaKind.IMAGE, MediaKind.ORTHO):
            continue
        georef = media_georef(row)
        pred = media_service.latest_prediction(row)
        if georef is None or georef["footprint"] is None:
            left_out.append({"media_id": row.id, "filename": row.filename, "why": no_footprint_why(georef)})
        elif row.kind == MediaKind.ORTHO and any(p.status == JobStatus.DONE for p in row.predictions):
            drawn.append((row, georef))  # its latest finished run (a later one may be queued)
        elif pred is None or pred.status != JobStatus.DONE:
            left_out.append({"media_id": row.id, "filename": row.filename,
                             "why": f"no finished prediction ({pred.status if pred else 'none'})"})
        else:
            drawn.append((row, georef))
    if not drawn:
        raise Conflict(f"flight {flight.id}: no photo or orthomosaic with a footprint and a finished prediction to "
                       f"make a mosaic of")
    try:
        mosaic = Mosaic([g["footprint_metric"] for _, g in drawn], [g["gsd_cm"] / 100 for _, g in drawn],
                        resolution_m, max_px)
    except MosaicError as exc:
        raise Invalid(f"flight {flight.id}: {exc}") from exc
    painted, ortho_read = [], {}
    for row, georef in drawn:
        try:
            if row.kind == MediaKind.ORTHO:
                cog = orthomosaics.tile_source(storage, row, "risk")[0]
                ortho_read[row.id] = mosaic.paint_raster(cog, georef["gsd_cm"] / 100)
            else:
                levels = record_levels(storage, row, table, DEFAULT_BUFFERS, records.get(row.id))
                mosaic.paint(levels, georef["footprint_metric"])
        except (*MAP_ERRORS, rasterio.errors.RasterioError) as exc:
            left_out.append({"media_id": row.id, "filename": row.filename, "why": f"map unreadable: {exc}"})
            continue
        painted.append(row.id)
    tags = {"GROUNDRISK_FLIGHT": str(flight.id), "GROUNDRISK_RESOLUTION_M": f"{mosaic.resolution_m:g}",
            "GROUNDRISK_COARSENED": "yes: the finest GSD's grid was over the size limit" if mosaic.coarsened else "no",
            "GROUNDRISK_RULE": default_rule().short(), "GROUNDRISK_BUFFERS": DEFAULT_BUFFERS.name,
            "GROUNDRISK_RISK_TABLE": f"{table.name} v{table.version}",
            "GROUNDRISK_OVERLAP": "the worst level where maps overlap and of the finer pixels a cell covers "
                                  "(uncertain L counts as L, below a probable L)",
            "GROUNDRISK_MEDIA": json.dumps(painted), "GROUNDRISK_LEFT_OUT": json.dumps(left_out),
            "GROUNDRISK_ORTHO_READ": json.dumps({str(k): v for k, v in ortho_read.items()})}
    with tempfile.TemporaryDirectory(prefix="groundrisk-mosaic-") as tmp:
        path = Path(tmp) / "mosaic.tif"
        mosaic.write(path, tags)
        return path.read_bytes()
