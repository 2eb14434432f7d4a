"""Flights on the map: GeoJSON and KML exports of a flight (footprints coloured by max level, landing zones,
probable people and vehicles, the operational volume and its coverage), its risk GeoTIFF mosaic, the volume's
upload, and the flight map page (Leaflet, offline; a basemap
when GROUNDRISK_BASEMAP_URL is set)."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query, Request, Response
from fastapi.responses import HTMLResponse

from app.deps import CurrentUser, SessionDep, StateDep, UploadForm, multipart_body
from app.geo.features import geojson_bytes, to_kml
from app.routes.pages import _page
from app.services import flights, geo, geo_exports
from app.services.errors import Invalid
from app.services.uploads import clean_filename

router = APIRouter(tags=["flights"])
GEOJSON = "application/geo+json"
KML = "application/vnd.google-earth.kml+xml"
GEOTIFF = "image/tiff; application=geotiff; profile=cloud-optimized"


def _download(body: bytes, media_type: str, name: str) -> Response:
    return Response(body, media_type=media_type, headers={"content-disposition": f'attachment; filename="{name}"'})


@router.get("/api/flights/{flight_id}/export.geojson", response_class=Response,
            responses={200: {"content": {GEOJSON: {}}, "description": "RFC 7946 FeatureCollection (EPSG:4326)"}})
def export_geojson(flight_id: int, session: SessionDep, state: StateDep) -> Response:
    """The flight's photo footprints (``max_level``: the gallery's highest risk level) and landing zones
    (points with ``radius_m`` and reasons); ``properties.not_drawn`` names the photos without a footprint."""
    fc = geo.flight_collection(session, state.storage, flights.get(session, flight_id))
    return _download(geojson_bytes(fc), GEOJSON, f"flight-{flight_id}.geojson")


@router.get("/api/flights/{flight_id}/export.kml", response_class=Response,
            responses={200: {"content": {KML: {}}, "description": "KML 2.2 document"}})
def export_kml(flight_id: int, session: SessionDep, state: StateDep) -> Response:
    """The same as export.geojson as KML (Google Earth, DJI Pilot): footprints filled in their max level's
    colour, zones as placemarks."""
    fc = geo.flight_collection(session, state.storage, flights.get(session, flight_id))
    return _download(to_kml(fc), KML, f"flight-{flight_id}.kml")


@router.get("/api/flights/{flight_id}/export.tif", response_class=Response,
            responses={200: {"content": {GEOTIFF: {}}, "description": "Cloud-Optimized GeoTIFF (UTM, risk palette)"}})
def export_mosaic(flight_id: int, session: SessionDep, state: StateDep,
                  resolution_m: Annotated[float | None, Query(gt=0, le=1000, description=(
                      "cell size in metres (default: the finest GSD of the photos, coarsened to fit the size "
                      "limit)"))] = None) -> Response:
    """The flight's risk mosaic: every analysed photo's risk layer warped onto one grid in the UTM zone of the
    flight's centre, the worst level where footprints overlap, 255 where no photo looked; a grid over the size
    limit is a 422 naming the finest resolution that fits; no photo to draw is a 409."""
    body = geo_exports.flight_mosaic(session, state.storage, flights.get(session, flight_id), resolution_m)
    return _download(body, GEOTIFF, f"flight-{flight_id}-risk.tif")


@router.put("/api/flights/{flight_id}/volume",
            openapi_extra=multipart_body({"file": {"type": "string", "format": "binary",
                                                   "description": "GeoJSON or KML polygon (EPSG:4326)"}}, ["file"]))
def put_volume(flight_id: int, form: UploadForm, session: SessionDep, user: CurrentUser) -> dict:
    """Set the flight's operational volume (flight geography + ground risk buffer) from a GeoJSON or KML polygon;
    a file without a usable polygon is a 422 that says why. Coverage: ``export.geojson``'s properties."""
    flight = flights.get(session, flight_id)
    files = form.files_named("file")
    if len(files) != 1:
        raise Invalid("file: send one GeoJSON or KML file (multipart field 'file')")
    volume = geo.set_volume(session, flight, clean_filename(files[0].filename), files[0].read(), user.username)
    return {k: volume[k] for k in ("filename", "uploaded_by", "uploaded_at")}


@router.delete("/api/flights/{flight_id}/volume")
def delete_volume(flight_id: int, session: SessionDep, user: CurrentUser) -> dict:
    """Remove the flight's operational volume (audited)."""
    geo.clear_volume(session, flights.get(session, flight_id), user.username)
    return {"deleted": True}


@router.get("/flights/{flight_id}/map", response_class=HTMLResponse, include_in_schema=False)
def flight_map_page(flight_id: int, request: Request, session: SessionDep, state: StateDep) -> HTMLResponse:
    return _page(request, "flight_map.html", flight=flights.get(session, flight_id),
                 basemap_url=state.settings.basemap_url)
