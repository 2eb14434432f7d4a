"""The flight map page (/flights/{id}/map) in headless Chromium, offline with no basemap: the geotagged photos'
footprints are drawn in their max level's colour, the scale bar and the cursor's coordinates show, hovering a
footprint shows its photo with the risk layer, a photo without a footprint is named, an operational volume
uploaded on the page is outlined with its coverage said, and a click on a footprint opens its viewer. Skipped
without playwright or /usr/bin/chromium unless CI is set."""

from __future__ import annotations

import os
import re

import httpx
import pytest

from tests.geo.test_geo_volume import kml
from tests.web.conftest import bearer, wait_job
from tests.web.test_browser import browser, page  # noqa: F401  (fixtures)
from tests.web.test_geo_exports import LAT, LON, geotagged_jpeg, plain_jpeg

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
    assert page.locator("path.leaflet-interactive").count() == 2  # the volume is drawn, not clickable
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
