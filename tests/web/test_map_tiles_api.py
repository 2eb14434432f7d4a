"""An orthomosaic's Web Mercator map tiles through a real server (GET /api/media/{id}/maptiles/{layer}/{z}/{x}/{y}.png
and its TileJSON): a GeoTIFF the test writes (UTM 33N, 5 cm/px, an alpha corner outside the mosaic) is uploaded and
run by its ortho job; at the native zoom the image's tile is the upload's pixels at the tile pixels' centres by a
hand transform (pyproj from EPSG:3857 back to the raster's CRS), transparent outside the mosaic; a one-cell level-5
hazard planted in the run's risk COG is in its tile in level 5's colour at every zoom from 0 to the last; tiles off
the mosaic or past the last zoom are 404, a photo has none, a run not finished is 409, and the tiles revalidate by
ETag."""

from __future__ import annotations

import io

import httpx
import numpy as np
import pytest
import rasterio
from PIL import Image

from app import models
from app.geo.raster import read_georeference
from app.risk.render import colorize_levels
from app.risk.taxonomy import IGNORE_INDEX
from app.services import orthomosaics
from app.storage import Storage
from tests.geo.test_geo_orthomosaic import write_ortho
from tests.geo.test_geo_worst_overviews import write_risk
from tests.geo.test_map_tiles import _clear, _tile_of, _to_raster
from tests.web.conftest import LiveServer, bearer, encode, make_settings, synthetic_rgb, wait_job
from tests.web.test_ortho_overview import unrun_ortho

W, H = 1200, 800
HAZARD = (500, 1000)  # row, col of the one level-5 cell planted in the run's risk COG


def _png(r: httpx.Response) -> np.ndarray:
    assert r.status_code == 200, r.text
    assert r.headers["content-type"] == "image/png" and r.headers["etag"]
    return np.asarray(Image.open(io.BytesIO(r.content)).convert("RGBA"))


@pytest.fixture(scope="module")
def run(tmp_path_factory, template_db, tiny_model):
    """(client, media item, the uploaded GeoTIFF, its georeference, the TileJSON of its risk layer) on a live
    server, its run's risk COG replaced by zeros with a nodata corner and one level-5 cell."""
    from dataclasses import replace

    base = tmp_path_factory.mktemp("maptiles")
    settings = replace(make_settings(base / "data", template_db, tiny_model), ortho_min_pixels=0)
    tif = write_ortho(base / "site.tif", W, H)
    like = read_georeference(tif)
    with LiveServer(settings) as server, httpx.Client(base_url=server.url, timeout=60,
                                                      headers=bearer("analyst")) as c:
        flight = c.post("/api/flights", json={"name": "map tiles"}).json()["id"]
        with tif.open("rb") as f:
            (item,) = c.post(f"/api/flights/{flight}/media", files=[("files", ("site.tif", f, "image/tiff"))]).json()
        assert wait_job(c.get, item["prediction"]["job"]["id"], timeout=300)["status"] == "done"
        pred = c.get(f"/api/media/{item['id']}").json()["prediction"]["id"]
        row = models.Media(id=item["id"], sha256=item["sha256"], width=W, height=H)
        levels = np.zeros((H, W), np.uint8)
        levels[:160, :240] = IGNORE_INDEX  # write_ortho's alpha corner: outside the mosaic
        levels[HAZARD] = 5
        write_risk(orthomosaics.output_path(Storage(settings.files_dir), row, pred, "risk"), like, levels)
        tilejson = c.get(f"/api/media/{item['id']}/maptiles/risk.json")
        assert tilejson.status_code == 200, tilejson.text
        yield c, item, tif, like, tilejson.json()


def test_the_tilejson_names_the_tiles_zooms_and_bounds(run):
    c, item, _, like, doc = run
    assert doc["tiles"] == [f"/api/media/{item['id']}/maptiles/risk/{{z}}/{{x}}/{{y}}.png"]
    assert doc["minzoom"] == 0 and doc["maxzoom"] == doc["native_zoom"] + 2 == 23  # 5 cm/px at 52.5° N
    corners = np.array(like.footprint["coordinates"][0])
    lo, hi = corners.min(axis=0) + 1e-8, corners.max(axis=0) - 1e-8  # (the footprint: to 8 decimals)
    west, south, east, north = doc["bounds"]
    assert west <= lo[0] < hi[0] <= east and south <= lo[1] < hi[1] <= north
    assert c.get(f"/api/media/{item['id']}/maptiles/image.json").json()["maxzoom"] == doc["maxzoom"]


def test_an_image_tile_at_the_native_zoom_is_the_uploads_pixels_by_hand(run):
    c, item, tif, like, doc = run
    z = doc["native_zoom"]
    with rasterio.open(tif) as src:
        rgba = src.read()
    alphas, past_edge = set(), 0
    for r, col in ((H / 2, W / 2), (160, 240), (0, 0)):  # the middle, the alpha corner's corner, the raster's
        tx, ty, _, _ = _tile_of(like, z, r, col)
        got = _png(c.get(f"/api/media/{item['id']}/maptiles/image/{z}/{tx}/{ty}.png"))
        cs, rs = _to_raster(like, z, tx, ty, 0.5, 0.5)
        clear = _clear(cs) & _clear(rs)
        inside = (cs >= 0) & (cs < W) & (rs >= 0) & (rs < H)
        at = clear & inside
        want = rgba[:, rs[at].astype(int), cs[at].astype(int)].T
        assert at.mean() > 0.2
        assert (got[at][:, 3] == want[:, 3]).all()  # the alpha corner: transparent
        assert (got[at][:, :3] == want[:, :3])[want[:, 3] > 0].all()
        assert (got[clear & ~inside][:, 3] == 0).all()  # past the raster's edge
        alphas, past_edge = alphas | set(want[:, 3].tolist()), past_edge + (clear & ~inside).sum()
    assert alphas == {0, 255} and past_edge > 1000


def test_a_one_cell_hazard_is_in_its_tile_in_its_colour_at_every_zoom(run):
    c, item, _, like, doc = run
    red = colorize_levels(np.array([[5]], np.uint8))[0, 0]
    for z in range(doc["maxzoom"] + 1):
        tx, ty, px, py = _tile_of(like, z, HAZARD[0] + 0.5, HAZARD[1] + 0.5)
        got = _png(c.get(f"/api/media/{item['id']}/maptiles/risk/{z}/{tx}/{ty}.png"))
        assert (got[py, px, :3] == red).all() and got[py, px, 3] == 255, z
        hot = np.argwhere((got[..., :3] == red).all(axis=2))
        assert np.abs(hot - (py, px)).max() <= 6, z  # only there (4 px a cell across at the last zoom)
    z = doc["native_zoom"]
    for r, col in ((150, 230), (20, 20)):  # the nodata corner: transparent
        tx, ty, px, py = _tile_of(like, z, r, col)
        assert _png(c.get(f"/api/media/{item['id']}/maptiles/risk/{z}/{tx}/{ty}.png"))[py, px, 3] == 0
    tx, ty, _, _ = _tile_of(like, z, 160, 240)  # across its corner
    alpha = _png(c.get(f"/api/media/{item['id']}/maptiles/risk/{z}/{tx}/{ty}.png"))[..., 3]
    assert (alpha == 0).any() and (alpha == 255).any()


def test_tiles_off_the_mosaic_are_404_and_the_tiles_revalidate(run):
    c, item, _, like, doc = run
    top = doc["maxzoom"]
    tx, ty, _, _ = _tile_of(like, top, H / 2, W / 2)
    for z, x, y in ((top + 1, 2 * tx, 2 * ty), (top, tx + 100, ty), (top, tx, ty + 100), (4, 16, 0)):
        r = c.get(f"/api/media/{item['id']}/maptiles/risk/{z}/{x}/{y}.png")
        assert r.status_code == 404 and "off the orthomosaic" in r.json()["detail"], (z, x, y, r.text)
    assert c.get(f"/api/media/{item['id']}/maptiles/probs/{top}/{tx}/{ty}.png").status_code == 422
    image = f"/api/media/{item['id']}/maptiles/image/{top}/{tx}/{ty}.png"
    first = c.get(image)
    assert "immutable" in first.headers["cache-control"]
    assert c.get(image, headers={"If-None-Match": first.headers["etag"]}).status_code == 304
    risk = c.get(f"/api/media/{item['id']}/maptiles/risk/{top}/{tx}/{ty}.png")
    assert risk.headers["cache-control"] == "no-cache" and risk.headers["etag"] != first.headers["etag"]
    assert httpx.get(c.base_url.join(image)).status_code == 401


def test_a_photo_has_no_map_tiles_and_an_unrun_orthomosaic_only_its_image(settings, tmp_path):
    with unrun_ortho(settings, tmp_path, "unrun") as (c, flight, item):
        (photo,) = c.post(f"/api/flights/{flight}/media",
                          files=[("files", ("a.jpg", encode(synthetic_rgb()), "image/jpeg"))]).json()
        r = c.get(f"/api/media/{photo['id']}/maptiles/risk.json")
        assert r.status_code == 404 and "not an orthomosaic" in r.json()["detail"]
        for url in ("maptiles/risk.json", "maptiles/risk/0/0/0.png", "maptiles/class/0/0/0.png"):
            assert c.get(f"/api/media/{item['id']}/{url}").status_code == 409, url
        doc = c.get(f"/api/media/{item['id']}/maptiles/image.json").json()
        assert doc["maxzoom"] == doc["native_zoom"] + 2
        assert _png(c.get(f"/api/media/{item['id']}/maptiles/image/0/0/0.png")).shape == (256, 256, 4)
