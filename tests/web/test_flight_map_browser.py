"""The flight map page (/flights/{id}/map) in headless Chromium, offline with no basemap: the geotagged photos'
footprints are drawn in their max level's colour, the scale bar and the cursor's coordinates show, hovering a
footprint shows its photo with the risk layer, a photo without a footprint is named, an operational volume
uploaded on the page is outlined with its coverage said, and a click on a footprint opens its viewer; the probable
people and vehicles are drawn one marker per export.geojson point in their level's colour, their popups give the
expected count (or "not assessable here" outside the validated domain) and their toggle hides them; an
orthomosaic's risk layer lies in place as Web Mercator tiles (app/geo/map_tiles.py) that load over its footprint,
opaque over the mosaic, with a toggle; hovering it says its domain check, and a click opens its viewer, whose
banner says it is outside the validated domain. Skipped without playwright or /usr/bin/chromium unless CI
is set."""

from __future__ import annotations

import os
import re
from dataclasses import replace

import httpx
import pytest

from app.risk.taxonomy import PERSON_CLASS_ID
from tests.geo.test_geo_orthomosaic import write_ortho
from tests.geo.test_geo_volume import kml
from tests.web.conftest import LiveServer, bearer, wait_job
from tests.web.test_browser import browser, logged_in_page, page  # noqa: F401  (fixtures)
from tests.web.test_geo_exports import LAT, LON, geotagged_jpeg, plain_jpeg
from tests.web.test_geo_outputs import CAR, PERSON_BLOCK, crafted

pytestmark = pytest.mark.browser


def test_flight_map_shows_footprints_and_opens_the_viewer(page, live_server, tmp_path):  # noqa: F811
    with httpx.Client(base_url=live_server.url, timeout=60, headers=bearer("analyst")) as http:
        flight = http.post("/api/flights", json={"name": "mapped"}).json()["id"]
        files = [("files", ("north.jpg", geotagged_jpeg(LAT + 0.0003, LON), "image/jpeg")),
                 ("files", ("south.jpg", geotagged_jpeg(LAT, LON), "image/jpeg")),
                 ("files", ("untagged.jpg", plain_jpeg(), "image/jpeg"))]
        items = http.post(f"/api/flights/{flight}/media", files=files).json()
        for item in items:
            assert wait_job(http.get, item["prediction"]["job"]["id"])["status"] == "done"
        fc = http.get(f"/api/flights/{flight}/export.geojson").json()
    feet = [f for f in fc["features"] if f["properties"]["kind"] == "footprint"]  # the tiny model's objects aside
    levels = {f["properties"]["media_id"]: f["properties"]["max_level"] for f in feet}
    page.goto(f"/flights/{flight}")
    page.click("#flight-map-link")
    page.wait_for_selector("#flight-map-page[data-ready='true']")
    assert page.url.endswith(f"/flights/{flight}/map")
    shapes = page.locator("path[data-media-id]")
    assert shapes.count() == 2
    taxonomy = page.evaluate("JSON.parse(document.getElementById('taxonomy').textContent).levels")
    for i in range(2):
        media_id = int(shapes.nth(i).get_attribute("data-media-id"))
        colour = taxonomy[levels[media_id]]["color"]
        assert shapes.nth(i).get_attribute("fill") == f"rgb({colour[0]}, {colour[1]}, {colour[2]})"
    assert page.locator(".leaflet-tile").count() == 0  # no basemap: nothing fetched from outside
    assert re.fullmatch(r"\d+ (m|km)", page.locator(".leaflet-control-scale-line").inner_text().strip())
    assert "2 footprints" in page.inner_text("#map-summary")
    assert page.inner_text("#not-drawn-count") == "1" and "untagged.jpg" in page.text_content("#not-drawn-list")
    box = page.locator("#flight-map").bounding_box()
    page.mouse.move(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
    lat, lon = map(float, re.match(r"([-\d.]+)°, ([-\d.]+)° \(WGS 84\)", page.inner_text("#map-cursor")).groups())
    assert abs(lat - (LAT + 0.00015)) < 0.0005 and abs(lon - LON) < 0.0005
    assert "No operational volume" in page.inner_text("#volume-summary")
    lons = [c[0] for f in feet for c in f["geometry"]["coordinates"][0]]
    lats = [c[1] for f in feet for c in f["geometry"]["coordinates"][0]]
    w, s, e, n = min(lons), min(lats), max(lons), max(lats)
    ring = [(w, s), (e + (e - w), s), (e + (e - w), n), (w, n), (w, s)]  # twice the photos' box, to the east
    path = tmp_path / "buffer.kml"
    path.write_bytes(kml(ring))
    with page.expect_navigation():
        page.set_input_files("#volume-file", str(path))
    page.wait_for_selector("#flight-map-page[data-ready='true']")
    summary = page.inner_text("#volume-summary")
    share = float(re.search(r"buffer.kml: ([\d.]+) % seen by the imagery", summary).group(1))
    assert 10 < share < 50, summary
    assert page.locator("path.leaflet-interactive:not(.map-object)").count() == 2  # the volume: drawn, not clickable
    assert page.locator("path[stroke='#143cdc']").count() == 1
    shapes = page.locator("path[data-media-id]")
    if shot_dir := os.environ.get("GROUNDRISK_MAP_SHOT"):
        page.screenshot(path=f"{shot_dir}/flight-map.png")
    target = int(shapes.first.get_attribute("data-media-id"))
    sb = shapes.first.bounding_box()
    page.mouse.move(sb["x"] + sb["width"] / 2, sb["y"] + sb["height"] / 2)  # the tooltip: the photo's risk layer
    layer = page.wait_for_selector(".leaflet-tooltip img.map-layer")
    page.wait_for_function("img => img.complete && img.naturalWidth > 0", arg=layer)
    assert "/layers/overlay.png" in layer.get_attribute("src")
    page.mouse.click(sb["x"] + sb["width"] / 2, sb["y"] + sb["height"] / 2)
    page.wait_for_url(re.compile(rf"/media/{target}$"))


def _rgb(colour) -> str:
    return f"rgb({colour[0]}, {colour[1]}, {colour[2]})"


def test_probable_people_and_vehicles_are_drawn_with_their_figures(page, live_server, settings):  # noqa: F811
    with httpx.Client(base_url=live_server.url, timeout=60, headers=bearer("analyst")) as http:
        flight = http.post("/api/flights", json={"name": "people"}).json()["id"]
        files = [("files", ("crowd.jpg", geotagged_jpeg(LAT, LON), "image/jpeg")),
                 ("files", ("far.jpg", geotagged_jpeg(LAT + 0.0004, LON), "image/jpeg"))]
        crowd, far = http.post(f"/api/flights/{flight}/media", files=files).json()
        for item in (crowd, far):
            assert wait_job(http.get, item["prediction"]["job"]["id"])["status"] == "done"
        car = (slice(150, 170), slice(40, 70))
        crafted(settings, crowd["prediction"]["id"], [(PERSON_CLASS_ID, PERSON_BLOCK), (CAR, car)])
        crafted(settings, far["prediction"]["id"], [(PERSON_CLASS_ID, PERSON_BLOCK)],  # out of domain: no count
                domain={"in_domain": False, "score": 0.9, "threshold": 0.5, "reasons": ["test"], "notes": [],
                        "summary": "outside the validated domain: test"})
        fc = http.get(f"/api/flights/{flight}/export.geojson").json()
    points = [f["properties"] for f in fc["features"] if f["properties"]["kind"] == "probable_object"]
    found = {(p["media_id"], p["object"]): p for p in points}  # (numbered across a photo's objects, largest first)
    assert len(points) == 3 and set(found) == {(crowd["id"], "person"), (crowd["id"], "vehicle"), (far["id"], "person")}
    page.goto(f"/flights/{flight}/map")
    page.wait_for_selector("#flight-map-page[data-ready='true']")
    markers = page.locator("path.map-object")
    assert markers.count() == len(points) == int(page.inner_text("#map-objects-count"))
    assert page.locator("path.map-object-person").count() == 2 and page.locator("path.map-object-vehicle").count() == 1
    taxonomy = page.evaluate("JSON.parse(document.getElementById('taxonomy').textContent).levels")
    fills = sorted(markers.nth(i).get_attribute("fill") for i in range(markers.count()))
    assert fills == sorted(_rgb(taxonomy[p["level"]]["color"]) for p in points)
    assert "3 probable people and vehicles" in page.inner_text("#map-summary")
    texts = {}
    for i in range(markers.count()):
        markers.nth(i).click()
        popup = page.wait_for_selector(".leaflet-popup-content .map-object-popup")
        text = popup.inner_text()
        texts[text.splitlines()[0]] = text  # its first line: the point's name
        page.click(".leaflet-popup-close-button")
        page.wait_for_selector(".leaflet-popup", state="detached")
    person, vehicle, unassessed = (texts[found[k]["name"]] for k in ((crowd["id"], "person"), (crowd["id"], "vehicle"),
                                                                     (far["id"], "person")))
    e = found[crowd["id"], "person"]["expected"]
    assert e is not None and f"expected people {e['expected']:.2f} (interval {e['low']:.2f}–{e['high']:.2f})" in person
    assert "probable person (person) · level 5" in person and "from the prediction" in person
    assert "not assessable here" in unassessed and "expected people" not in unassessed
    assert "probable vehicle (car) · level 4" in vehicle and "no expected count" in vehicle
    page.uncheck("#map-objects")  # the layer's toggle
    assert page.locator("path.map-object").count() == 0
    page.check("#map-objects")
    assert page.locator("path.map-object").count() == len(points)
    legend = page.inner_text("#map-legend")
    assert "probable person" in legend and "probable vehicle" in legend


def test_an_orthomosaic_shows_its_risk_layer_in_place_its_domain_and_opens_its_viewer(browser, settings,  # noqa: F811
                                                                                        tmp_path):
    tif = write_ortho(tmp_path / "high.tif", 1200, 800, gsd=0.10)  # 10 cm/px: outside the tiny card's 0.5-8
    with LiveServer(replace(settings, ortho_min_pixels=0)) as server:
        with httpx.Client(base_url=server.url, timeout=60, headers=bearer("analyst")) as http:
            flight = http.post("/api/flights", json={"name": "ortho map"}).json()["id"]
            with tif.open("rb") as f:
                (item,) = http.post(f"/api/flights/{flight}/media",
                                    files=[("files", ("high.tif", f, "image/tiff"))]).json()
            assert wait_job(http.get, item["prediction"]["job"]["id"], timeout=300)["status"] == "done"
        context, pg, errors = logged_in_page(browser, server.url, "analyst", (1400, 900))
        try:
            failed = []
            pg.on("response", lambda r: "/maptiles/" in r.url and r.status != 200 and failed.append(r.url))
            pg.goto(f"/flights/{flight}/map")
            pg.wait_for_selector("#flight-map-page[data-ready='true']")
            assert pg.inner_text("#map-ortho-count") == "1"
            shape = pg.locator(f"path[data-media-id='{item['id']}']")
            assert shape.get_attribute("fill-opacity") == "0"  # the risk layer in place shows through
            pg.wait_for_function("() => { const t = [...document.querySelectorAll('.map-ortho-risk img')];"
                                 " return t.length > 0 && t.every((i) => i.complete && i.naturalWidth === 256); }")
            tiles = pg.locator(".map-ortho-risk img.leaflet-tile")
            srcs = [tiles.nth(i).get_attribute("src") for i in range(tiles.count())]
            assert all(f"/api/media/{item['id']}/maptiles/risk/" in src for src in srcs), srcs
            box = shape.bounding_box()
            boxes = [tiles.nth(i).bounding_box() for i in range(tiles.count())]
            assert min(b["x"] for b in boxes) <= box["x"] + 1 and min(b["y"] for b in boxes) <= box["y"] + 1
            assert max(b["x"] + b["width"] for b in boxes) >= box["x"] + box["width"] - 1
            assert max(b["y"] + b["height"] for b in boxes) >= box["y"] + box["height"] - 1  # over the footprint
            centre = (box["x"] + box["width"] * 0.6, box["y"] + box["height"] * 0.6)  # inside the mosaic
            alpha = pg.evaluate("""([x, y]) => {
                const img = [...document.querySelectorAll('.map-ortho-risk img')].find((i) => {
                  const r = i.getBoundingClientRect();
                  return x >= r.left && x < r.right && y >= r.top && y < r.bottom; });
                const r = img.getBoundingClientRect();
                const c = document.createElement('canvas');
                c.width = c.height = 256;
                const g = c.getContext('2d');
                g.drawImage(img, 0, 0);
                return g.getImageData(Math.floor((x - r.left) / r.width * 256),
                                      Math.floor((y - r.top) / r.height * 256), 1, 1).data[3]; }""", list(centre))
            assert alpha == 255, "the risk layer's tile is opaque over the mosaic"
            pg.uncheck("#map-ortho-risk")  # the layer's toggle: off, the footprint filled again
            assert pg.locator(".map-ortho-risk").count() == 0 and shape.get_attribute("fill-opacity") == "0.45"
            pg.check("#map-ortho-risk")
            pg.wait_for_selector(".map-ortho-risk img.leaflet-tile-loaded")
            assert shape.get_attribute("fill-opacity") == "0"
            pg.mouse.move(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
            tip = pg.wait_for_selector(".leaflet-tooltip img.map-layer")
            pg.wait_for_function("img => img.complete && img.naturalWidth > 0", arg=tip)
            assert "Warning: outside the validated domain: GSD 10 cm/px outside the validated range" in \
                pg.inner_text(".leaflet-tooltip")
            assert not failed, failed
            pg.mouse.click(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
            pg.wait_for_url(re.compile(rf"/media/{item['id']}$"))
            pg.wait_for_selector("#ortho-page[data-ready='true']")
            banner = pg.locator("#domain-banner")
            assert banner.is_visible()
            assert banner.inner_text().startswith("Warning: outside the validated domain: GSD 10 cm/px outside the "
                                                  "validated range")
            assert not errors, errors
        finally:
            context.close()
