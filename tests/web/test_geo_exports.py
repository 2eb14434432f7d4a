"""Flights on the map through the API: each upload's georeference stored at upload (media.georef), the flight's
export.geojson (footprints coloured by max level, zones as points inside them, photos without a footprint
named) and export.kml (parses; one placemark per feature), the operational volume (PUT as KML or GeoJSON, its
coverage in the export, refusals that say why, audited removal), the basemap setting and its CSP origin."""

from __future__ import annotations

import io
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from PIL import Image
from shapely.geometry import Point, shape
from sqlalchemy import select

from app import models
from app.config import Settings, SettingsError
from app.db import make_engine, make_session_factory
from tests.geo.test_geo_footprint import DJI_XMP
from tests.web.conftest import bearer, grass_prediction, synthetic_rgb, wait_job

LAT, LON = 47.3977, 8.5456  # UTM zone 32N


def geotagged_jpeg(lat: float = LAT, lon: float = LON, xmp: bytes | None = DJI_XMP, w: int = 300,
                   h: int = 200) -> bytes:
    """A JPEG with GPS EXIF (Pillow), a DJI Phantom 4 Pro model and focal length, and the DJI XMP packet."""
    exif = Image.Exif()
    exif[0x010F], exif[0x0110] = "DJI", "FC6310"
    exif[0x8769] = {0x920A: 8.8}

    def dms(v: float) -> tuple[float, float, float]:
        d = int(v)
        m = int((v - d) * 60)
        return float(d), float(m), round((v - d - m / 60) * 3600, 4)

    exif[0x8825] = {1: "N", 2: dms(lat), 3: "E", 4: dms(lon), 6: 520.0}
    buf = io.BytesIO()
    Image.fromarray(synthetic_rgb(w, h)).save(buf, "JPEG", exif=exif.tobytes(), **({"xmp": xmp} if xmp else {}))
    return buf.getvalue()


def plain_jpeg() -> bytes:
    buf = io.BytesIO()
    Image.fromarray(synthetic_rgb(300, 200)).save(buf, "JPEG")
    return buf.getvalue()


def upload(client, flight: int, files: list[tuple[str, bytes]]) -> list[dict]:
    items = client.post(f"/api/flights/{flight}/media",
                        files=[("files", (n, d, "image/jpeg")) for n, d in files]).json()
    for item in items:
        assert wait_job(client.get, item["prediction"]["job"]["id"])["status"] == "done"
    return items


def stored_georef(settings: Settings, media_id: int) -> dict | None:
    engine = make_engine(settings.database_url)
    try:
        with make_session_factory(engine)() as session:
            return session.scalar(select(models.Media.georef).where(models.Media.id == media_id))
    finally:
        engine.dispose()


def test_upload_stores_georef_and_flight_exports(client, settings):
    flight = client.post("/api/flights", json={"name": "survey"}).json()["id"]
    tagged, plain = upload(client, flight, [("tagged.jpg", geotagged_jpeg()), ("plain.jpg", plain_jpeg())])
    geo = stored_georef(settings, tagged["id"])
    assert geo["status"] == "known" and geo["footprint_metric"]["crs"] == "EPSG:32632"
    assert geo["sources"]["altitude_agl_m"] == "xmp RelativeAltitude (above take-off)"
    assert geo["sources"]["sensor_width_mm"].startswith("camera table")
    assert geo["tags"]["values"]["gps_altitude_m"] == 520.0
    # 30.2 m, 13.2 mm sensor, 8.8 mm lens, 300 px wide: 15.1 cm/px
    assert geo["gsd_cm"] == pytest.approx(30.2 * 13.2 / (8.8 * 300) * 100, rel=1e-3)
    assert stored_georef(settings, plain["id"])["status"] == "unknown"

    r = client.get(f"/api/flights/{flight}/export.geojson")
    assert r.status_code == 200 and r.headers["content-type"] == "application/geo+json"
    assert 'filename="flight-' in r.headers["content-disposition"]
    fc = r.json()
    (foot,) = [f for f in fc["features"] if f["properties"]["kind"] == "footprint"]
    gallery = {m["id"]: m for m in client.get(f"/api/flights/{flight}/media").json()}
    assert foot["properties"]["media_id"] == tagged["id"] and foot["properties"]["url"] == f"/media/{tagged['id']}"
    assert foot["properties"]["max_level"] == gallery[tagged["id"]]["risk"]["max_level"] is not None
    poly = shape(foot["geometry"])
    assert poly.contains(Point(LON, LAT))
    # 45.3 m x 30.2 m on the ground
    assert poly.area * (111_320 * np.cos(np.radians(LAT))) * 110_574 == pytest.approx(45.3 * 30.2, rel=0.01)
    (missing,) = fc["properties"]["not_drawn"]
    assert missing["media_id"] == plain["id"] and "unknown" in missing["why"]


def test_zones_are_points_inside_their_footprint_and_kml_placemarks(client, settings):
    flight = client.post("/api/flights", json={"name": "zones"}).json()["id"]
    (item,) = upload(client, flight, [("grass.jpg", geotagged_jpeg())])
    grass_prediction(settings, item["prediction"]["id"], None, (200, 300))  # all grass: room for zones
    zones_px = client.get(f"/api/media/{item['id']}/landing-zones").json()["landing_zones"]  # the viewer's
    fc = client.get(f"/api/flights/{flight}/export.geojson").json()
    (foot,) = [f for f in fc["features"] if f["properties"]["kind"] == "footprint"]
    poly = shape(foot["geometry"])
    zones = [f for f in fc["features"] if f["properties"]["kind"] == "landing_zone"]
    assert zones and len(zones) == len(zones_px)
    for z, px in zip(zones, zones_px):
        assert poly.contains(Point(z["geometry"]["coordinates"])) and z["properties"]["media_id"] == item["id"]
        assert (z["properties"]["radius_px"], z["properties"]["radius_m"]) == (px["radius_px"], px["radius_m"])
    # the first zone's pixel maps into the footprint where its share of the width and height says
    ring = np.array(foot["geometry"]["coordinates"][0])
    u, v = (zones_px[0]["x"] + 0.5) / 300, (zones_px[0]["y"] + 0.5) / 200
    expected = ring[0] + u * (ring[1] - ring[0]) + v * (ring[3] - ring[0])
    np.testing.assert_allclose(zones[0]["geometry"]["coordinates"], expected, atol=1e-6)
    k = client.get(f"/api/flights/{flight}/export.kml")
    assert k.status_code == 200 and k.headers["content-type"].startswith("application/vnd.google-earth.kml+xml")
    root = ET.fromstring(k.content)
    ns = {"k": "http://www.opengis.net/kml/2.2"}
    marks = root.findall(".//k:Placemark", ns)
    assert len(marks) == len(fc["features"])
    level = foot["properties"]["max_level"]
    assert marks[0].find("k:styleUrl", ns).text == f"#level-{level}"
    ring = [tuple(map(float, p.split(","))) for p in marks[0].find(".//k:coordinates", ns).text.split()]
    assert ring == [tuple(c) for c in foot["geometry"]["coordinates"][0]]
    styles = {s.get("id"): s.find("k:PolyStyle/k:color", ns).text for s in root.findall(".//k:Style", ns)}
    assert styles["level-5"] == "80" + "".join(f"{c:02x}" for c in reversed(_level_colour(5)))


def _level_colour(level: int) -> tuple[int, int, int]:
    from app.risk.taxonomy import LEVELS

    return LEVELS[level].color


def test_flight_fields_reshape_the_footprint(client):
    flight = client.post("/api/flights", json={"name": "edited"}).json()["id"]
    upload(client, flight, [("a.jpg", geotagged_jpeg())])
    before = shape(client.get(f"/api/flights/{flight}/export.geojson").json()["features"][0]["geometry"])
    assert client.patch(f"/api/flights/{flight}", json={"altitude_m": 60.4}).status_code == 200
    after = client.get(f"/api/flights/{flight}/export.geojson").json()["features"][0]
    assert shape(after["geometry"]).area == pytest.approx(4 * before.area, rel=1e-3)
    assert after["properties"]["sources"]["altitude_agl_m"] == "flight altitude (height above ground)"


def test_not_nadir_photo_is_named_not_drawn(client):
    flight = client.post("/api/flights", json={"name": "oblique"}).json()["id"]
    xmp = DJI_XMP.replace(b"-89.90", b"-45.0")
    (item,) = upload(client, flight, [("oblique.jpg", geotagged_jpeg(xmp=xmp))])
    fc = client.get(f"/api/flights/{flight}/export.geojson").json()
    assert fc["features"] == []
    assert "not a nadir photo" in fc["properties"]["not_drawn"][0]["why"]


def test_exports_of_a_missing_flight_are_404(client):
    for fmt in ("geojson", "kml"):
        r = client.get(f"/api/flights/999999/export.{fmt}")
        assert r.status_code == 404 and "flight 999999 not found" in r.text


def test_basemap_setting_is_checked_and_allowed_by_the_csp(tmp_path, template_db, tiny_model):
    from fastapi.testclient import TestClient

    from app.main import create_app
    from tests.web.conftest import login, make_settings

    with pytest.raises(SettingsError, match="GROUNDRISK_BASEMAP_URL"):
        Settings.from_env(env={"GROUNDRISK_BASEMAP_URL": "javascript:alert(1)"})
    with pytest.raises(SettingsError, match=r"\{z\}"):
        Settings.from_env(env={"GROUNDRISK_BASEMAP_URL": "https://tiles.example.org/tile.png"})
    base = make_settings(tmp_path / "data", template_db, tiny_model)
    url = "https://tiles.example.org/{z}/{x}/{y}.png"
    settings = Settings(**{**base.__dict__, "basemap_url": url})
    with TestClient(create_app(settings)) as c:
        login(c)
        flight = c.post("/api/flights", json={"name": "b"}).json()["id"]
        r = c.get(f"/flights/{flight}/map", headers={"accept": "text/html"})
        assert r.status_code == 200 and f'data-basemap-url="{url}"' in r.text
        assert "img-src 'self' https://tiles.example.org data:" in r.headers["content-security-policy"]


def test_operational_volume_coverage_in_the_exports(client):
    from tests.geo.test_geo_volume import kml

    flight = client.post("/api/flights", json={"name": "volume"}).json()["id"]
    upload(client, flight, [("a.jpg", geotagged_jpeg())])
    foot = shape(client.get(f"/api/flights/{flight}/export.geojson").json()["features"][0]["geometry"])
    # the volume: the footprint's bounding box doubled in width to the east, so the footprint covers
    # (its area) / (2 x box area) of it
    minx, miny, maxx, maxy = foot.bounds
    ring = [(minx, miny), (2 * maxx - minx, miny), (2 * maxx - minx, maxy), (minx, maxy), (minx, miny)]
    r = client.put(f"/api/flights/{flight}/volume", files={"file": ("buffer.kml", kml(ring), "application/xml")})
    assert r.status_code == 200 and r.json()["filename"] == "buffer.kml" and r.json()["uploaded_by"] == "analyst"
    fc = client.get(f"/api/flights/{flight}/export.geojson").json()
    vol = fc["properties"]["operational_volume"]
    box = shape({"type": "Polygon", "coordinates": [ring]})
    assert vol["covered_share"] == pytest.approx(foot.area / box.area, rel=0.01)
    kinds = [f["properties"]["kind"] for f in fc["features"]]
    assert kinds.count("operational_volume") == 1 and kinds.count("not_seen") == 1
    (unseen,) = [f for f in fc["features"] if f["properties"]["kind"] == "not_seen"]
    assert shape(unseen["geometry"]).area == pytest.approx(box.area - foot.area, rel=0.01)
    root = ET.fromstring(client.get(f"/api/flights/{flight}/export.kml").content)
    ns = {"k": "http://www.opengis.net/kml/2.2"}
    urls = [m.find("k:styleUrl", ns).text for m in root.findall(".//k:Placemark", ns)]
    assert "#volume" in urls and "#not-seen" in urls

    bad = client.put(f"/api/flights/{flight}/volume", files={"file": ("p.geojson", b'{"type": "Point"}', "x/y")})
    assert bad.status_code == 422 and "p.geojson: no polygon found" in bad.text
    assert client.get(f"/api/flights/{flight}/export.geojson").json()["properties"]["operational_volume"]
    assert client.delete(f"/api/flights/{flight}/volume").json() == {"deleted": True}
    assert client.get(f"/api/flights/{flight}/export.geojson").json()["properties"]["operational_volume"] is None
    events = client.get("/api/audit", headers=bearer("admin")).json()
    actions = [e["action"] for e in (events["items"] if isinstance(events, dict) else events)]
    assert "flight.volume" in actions and "flight.volume.delete" in actions


def test_volume_is_for_analysts(app_client):
    flight = app_client.post("/api/flights", json={"name": "v"}, headers=bearer("analyst")).json()["id"]
    r = app_client.put(f"/api/flights/{flight}/volume", files={"file": ("v.kml", b"<kml/>", "application/xml")},
                       headers=bearer("annotator"))
    assert r.status_code == 403


def test_uploaded_geotiff_is_drawn_from_its_geotransform(client, tmp_path):
    from tests.geo.test_geo_orthomosaic import write_ortho

    tif = write_ortho(tmp_path / "ortho.tif", 320, 256, alpha_corner=False)
    flight = client.post("/api/flights", json={"name": "ortho", "altitude_m": 999.0}).json()["id"]
    (item,) = client.post(f"/api/flights/{flight}/media",
                          files=[("files", ("ortho.tif", tif.read_bytes(), "image/tiff"))]).json()
    assert wait_job(client.get, item["prediction"]["job"]["id"])["status"] == "done"
    (foot,) = [f for f in client.get(f"/api/flights/{flight}/export.geojson").json()["features"]
               if f["properties"]["kind"] == "footprint"]
    assert foot["properties"]["sources"] == {"footprint": "geotransform", "gsd_cm": "geotransform"}
    assert foot["properties"]["gsd_cm"] == pytest.approx(5.0, rel=1e-3)  # the flight's altitude plays no part
    from app.geo.raster import read_georeference

    assert foot["geometry"] == read_georeference(tif).footprint
