"""An orthomosaic's map tiles: GET /api/media/{id}/tiles/{layer}/{z}/{x}/{y}.png (app.services.orthomosaics)."""

from __future__ import annotations

from typing import Literal

from fastapi import APIRouter, Request, Response

from app.deps import SessionDep, StateDep
from app.routes.common import IMMUTABLE
from app.services import media, orthomosaics

router = APIRouter(prefix="/api/media", tags=["media"])
TileLayer = Literal["image", "class", "risk", "confidence"]


@router.get("/{media_id}/tiles/{layer}/{z}/{x}/{y}.png", response_class=Response,
            responses={200: {"content": {"image/png": {}}},
                       404: {"description": "not an orthomosaic, or a tile outside the raster"},
                       409: {"description": "a layer of an orthomosaic whose run has not finished"}})
def get_tile(media_id: int, layer: TileLayer, z: int, x: int, y: int, request: Request, session: SessionDep,
             state: StateDep) -> Response:
    """A 256 px RGBA tile of an orthomosaic for a map in raster pixels (Leaflet ``L.CRS.Simple``): at the largest
    zoom one tile pixel is one raster pixel, each zoom below halves it (read from the COG's overviews). ``image``
    is the upload; ``class``, ``risk`` (the default table, the shipped decision rule and the default safety
    buffers of the run) and ``confidence`` the latest finished run's COGs in the project's palettes; transparent
    outside the mosaic. ETag per content; the image's tiles never change, the layers' change with a new run."""
    row = media.get(session, media_id)
    path, version = orthomosaics.tile_source(state.storage, row, layer)
    etag = f'"{version}-{layer}-{z}-{x}-{y}"'
    headers = {"ETag": etag, "Cache-Control": IMMUTABLE if layer == "image" else "no-cache"}
    if request.headers.get("if-none-match") == etag:
        return Response(status_code=304, headers=headers)
    return Response(orthomosaics.tile_png(path, row, layer, z, x, y), media_type="image/png", headers=headers)
