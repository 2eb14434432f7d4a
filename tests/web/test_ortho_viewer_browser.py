"""The orthomosaic viewer in headless Chromium: a 3000 x 2000 GeoTIFF uploaded to a real server and run by its
ortho job opens (from the flight's gallery link, /media/{id}) as a Leaflet map of tiles: image tiles and risk tiles
are fetched (counted, every one a 200 PNG), the layer selector switches to class tiles, zooming in fetches the
full-resolution zoom's tiles, the opacity slider sets the layer's opacity, and the domain banner says the run's
validated-domain check. Skipped without playwright or
/usr/bin/chromium unless CI is set."""

from __future__ import annotations

import re

import httpx
import pytest

from tests.geo.test_geo_orthomosaic import write_ortho
from tests.web.conftest import bearer, wait_job
from tests.web.test_browser import browser, page  # noqa: F401  (fixtures)

pytestmark = pytest.mark.browser
TILE_URL = re.compile(r"/api/media/(\d+)/tiles/(\w+)/(-?\d+)/(-?\d+)/(-?\d+)\.png")


def http_get(server, url: str) -> dict:
    return httpx.get(server.url + url, headers=bearer("analyst"), timeout=60).json()


def test_the_ortho_page_pans_and_zooms_the_image_and_its_layers_through_tiles(page, live_server,  # noqa: F811
                                                                               tmp_path):
    tif = write_ortho(tmp_path / "site.tif", 3000, 2000)
    with httpx.Client(base_url=live_server.url, timeout=60, headers=bearer("analyst")) as http:
        flight = http.post("/api/flights", json={"name": "ortho"}).json()["id"]
        with tif.open("rb") as f:
            (item,) = http.post(f"/api/flights/{flight}/media", files=[("files", ("site.tif", f, "image/tiff"))]).json()
        assert wait_job(http.get, item["prediction"]["job"]["id"], timeout=300)["status"] == "done"
    tiles: list[tuple[str, int, int]] = []

    def seen(response):
        if m := TILE_URL.search(response.url):
            tiles.append((m.group(2), int(m.group(3)), response.status))
            assert response.headers["content-type"] == "image/png"

    page.on("response", seen)
    page.goto(f"/flights/{flight}")
    page.click(f"a[href='/media/{item['id']}']")
    page.wait_for_selector("#ortho-page[data-ready='true']")
    assert page.inner_text("#ortho-status") == "run done"
    page.wait_for_function("document.querySelectorAll('.leaflet-tile-loaded').length >= 2")
    page.wait_for_load_state("networkidle")
    assert all(status == 200 for _, _, status in tiles), tiles
    assert sum(1 for layer, _, _ in tiles if layer == "image") >= 1
    assert sum(1 for layer, _, _ in tiles if layer == "risk") >= 1
    assert "GSD 5.00 cm/px" in page.inner_text("#ortho-page .toolbar")
    # the run's domain check: 5 cm/px is inside the tiny card's 0.5-8 cm/px, but the tiny net's 256 px input
    # needs more tiles per 2048 px window than the budget, so the scale is capped: outside, as a photo would be
    domain = http_get(live_server, f"/api/media/{item['id']}")["prediction"]["domain"]
    assert domain["in_domain"] is False and domain["reasons"] and domain["reasons"][0].startswith("scale capped")
    assert page.inner_text("#domain-banner").startswith(f"Warning: {domain['summary']}.")
    assert page.locator("details.legend").count() == 1
    with page.expect_response(lambda r: "/tiles/class/" in r.url):
        page.select_option("#ortho-layer", "class")
    page.wait_for_load_state("networkidle")
    assert any(layer == "class" for layer, _, _ in tiles)
    page.fill("#ortho-opacity", "0.3")
    page.dispatch_event("#ortho-opacity", "input")
    opacities = page.evaluate("[...document.querySelectorAll('.leaflet-layer')].map((e) => e.style.opacity)")
    assert "0.3" in opacities
    before = len(tiles)
    with page.expect_response(lambda r: "/tiles/class/4/" in r.url):
        page.evaluate("window.groundrisk.ortho.map.setZoom(4)")
    page.wait_for_load_state("networkidle")
    deep = [(layer, z) for layer, z, _ in tiles[before:]]
    assert ("image", 4) in deep and ("class", 4) in deep, deep
    assert all(status == 200 for _, _, status in tiles), "no tile outside the raster is asked for"
