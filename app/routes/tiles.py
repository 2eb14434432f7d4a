"""An orthomosaic's tiles: in raster pixels, GET /api/media/{id}/tiles/{layer}/{z}/{x}/{y}.png (app.services.
orthomosaics), and in place on a web map, GET /api/media/{id}/maptiles/{layer}/{z}/{x}/{y}.png with its TileJSON
(app.geo.map_tiles)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Literal

from fastapi import APIRouter, Request, Response

from app.deps import SessionDep, StateDep
from app.geo import map_tiles
from app.routes.common import IMMUTABLE
from app.services import media, orthomosaics

router = APIRouter(prefix="/api/media", tags=["media"])
TileLayer = Literal["image", "class", "risk", "confidence"]
TILE_RESPONSES = {200: {"content": {"image/png": {}}},
                  404: {"description": "not an orthomosaic, or a tile outside the raster"},
                  409: {"description": "a layer of an orthomosaic whose run has not finished"}}


def _png(request: Request, etag: str, layer: str, render: Callable[[], bytes]) -> Response:
    """``render()``'s PNG with ``etag`` (304 when the client has it); the image's never changes, the layers' change
    with a new run (revalidated)."""
    headers = {"ETag": etag, "Cache-Control": IMMUTABLE if layer == "image" else "no-cache"}
    if request.headers.get("if-none-match") == etag:
        return Response(status_code=304, headers=headers)
    return Response(render(), media_type="image/png", headers=headers)


@router.get("/{media_id}/tiles/{layer}/{z}/{x}/{y}.png", response_class=Response, responses=TILE_RESPONSES)
def get_tile(media_id: int, layer: TileLayer, z: int, x: int, y: int, request: Request, session: SessionDep,
             state: StateDep) -> Response:
    """A 256 px RGBA tile of an orthomosaic for a map in raster pixels (Leaflet ``L.CRS.Simple``): at the largest
    zoom one tile pixel is one raster pixel, each zoom below halves it (read from the COG's overviews). ``image``
    is the upload; ``class``, ``risk`` (the default table, the shipped decision rule and the default safety
    buffers of the run) and ``confidence`` the latest finished run's COGs in the project's palettes; transparent
    outside the mosaic. ETag per content; the image's tiles never change, the layers' change with a new run."""
    row = media.get(session, media_id)
    path, version = orthomosaics.tile_source(state.storage, row, layer)
    return _png(request, f'"{version}-{layer}-{z}-{x}-{y}"', layer,
                lambda: orthomosaics.tile_png(path, row, layer, z, x, y))


@router.get("/{media_id}/maptiles/{layer}/{z}/{x}/{y}.png", response_class=Response, responses=TILE_RESPONSES)
def get_map_tile(media_id: int, layer: TileLayer, z: int, x: int, y: int, request: Request, session: SessionDep,
                 state: StateDep) -> Response:
    """A 256 px RGBA Web Mercator tile (XYZ, EPSG:3857) of an orthomosaic's layer, warped in place for a web map
    (Leaflet's ``L.tileLayer``): the layers and colours of ``/tiles``, transparent outside the mosaic; the risk
    layer holds the worst level of every cell a tile pixel meets, so a one-pixel hazard shows at every zoom. Zoom 0
    to two past the mosaic's native one (``maptiles/{layer}.json``); 404 for a tile off the mosaic."""
    row = media.get(session, media_id)
    path, version = orthomosaics.tile_source(state.storage, row, layer)
    return _png(request, f'"{version}-map-{layer}-{z}-{x}-{y}"', layer,
                lambda: map_tiles.map_tile_png(path, layer, z, x, y))


@router.get("/{media_id}/maptiles/{layer}.json")
def get_map_tilejson(media_id: int, layer: TileLayer, session: SessionDep, state: StateDep) -> dict:
    """The TileJSON 3.0.0 of an orthomosaic's layer as Web Mercator tiles: the tiles' URL template, ``minzoom``
    0, ``maxzoom`` (two past ``native_zoom``: the first zoom whose pixel is no larger than the mosaic's cell) and
    ``bounds`` (degrees) for a web map; 409 for a layer of a run not finished."""
    row = media.get(session, media_id)
    path, _ = orthomosaics.tile_source(state.storage, row, layer)
    return map_tiles.tilejson(path, f"/api/media/{media_id}/maptiles/{layer}/{{z}}/{{x}}/{{y}}.png",
                              f"{row.filename} · {layer}")
