"""An orthomosaic through the server: a 3000 x 2000 GeoTIFF the test writes is uploaded to a real server (stored
as kind ``ortho``, streamed), its ``ortho`` job runs the real (tiny) model window by window into COGs, and the
tiles of the image and of every layer come back in the project's palettes with the COGs' own pixels at the
largest zoom, 404 outside the raster; bad GeoTIFFs are refused by name."""

from __future__ import annotations

import io
import time
from dataclasses import replace

import httpx
import numpy as np
import pytest
import rasterio
from PIL import Image
from rasterio.transform import from_origin

from app.geo.tiles import TILE, max_zoom
from app.risk.render import colorize_classes, colorize_levels, confidence_heatmap
from app.services import orthomosaics
from app.storage import Storage
from tests.geo.test_geo_orthomosaic import write_ortho
from tests.web.conftest import LiveServer, bearer, encode, synthetic_rgb, wait_job

W, H = 3000, 2000


def _tile(c, media_id: int, layer: str, z: int, x: int, y: int) -> np.ndarray:
    r = c.get(f"/api/media/{media_id}/tiles/{layer}/{z}/{x}/{y}.png")
    assert r.status_code == 200, r.text
    assert r.headers["content-type"] == "image/png" and r.headers["etag"]
    return np.asarray(Image.open(io.BytesIO(r.content)).convert("RGBA"))


@pytest.fixture(scope="module")
def ortho_run(tmp_path_factory, template_db, tiny_model):
    """A live server with one orthomosaic uploaded and run (module-wide: the run is the slow part)."""
    from tests.web.conftest import make_settings

    base = tmp_path_factory.mktemp("ortho")
    settings = make_settings(base / "data", template_db, tiny_model)
    tif = write_ortho(base / "site.tif", W, H)
    with LiveServer(settings) as server, httpx.Client(base_url=server.url, timeout=60,
                                                      headers=bearer("analyst")) as c:
        flight = c.post("/api/flights", json={"name": "ortho"}).json()["id"]
        with tif.open("rb") as f:
            r = c.post(f"/api/flights/{flight}/media", files=[("files", ("site.tif", f, "image/tiff"))])
        assert r.status_code == 200, r.text
        (item,) = r.json()
        job = wait_job(c.get, item["prediction"]["job"]["id"], timeout=300)
        yield c, settings, tif, item, job


def test_a_large_geotiff_is_stored_as_an_orthomosaic_and_run_window_by_window(ortho_run):
    c, settings, tif, item, job = ortho_run
    assert item["kind"] == "ortho" and (item["width"], item["height"]) == (W, H)
    assert job["status"] == "done", job
    assert job["kind"] == "ortho" and job["result"]["windows"] == 2  # 2048 px windows over 3000 x 2000
    assert job["result"]["seen_share"] == pytest.approx(1 - (600 * 400) / (W * H), abs=1e-3)
    media = c.get(f"/api/media/{item['id']}").json()
    assert media["prediction"]["status"] == "done" and len(media["prediction"]["class_shares"]) == 24
    fc = c.get(f"/api/flights/{item['flight_id']}/export.geojson").json()  # on the flight's map, with its zones
    (foot,) = [f for f in fc["features"] if f["properties"]["kind"] == "footprint"]
    assert foot["properties"]["sources"] == {"footprint": "geotransform", "gsd_cm": "geotransform"}
    assert foot["properties"]["max_level"] == job["result"]["max_level"]
    zones = [f for f in fc["features"] if f["properties"]["kind"] == "landing_zone"]
    # (the tiny model leaves no zone on this raster: this only checks that none is invented)
    want = [[z["lon"], z["lat"]] for z in job["result"]["landing_zones"]]
    assert [z["geometry"]["coordinates"] for z in zones] == want
    assert c.get(f"/api/flights/{item['flight_id']}/export.kml").status_code == 200
    for export in ("report.json", "report.html", "export.tif"):  # an orthomosaic in the flight breaks none
        assert c.get(f"/api/flights/{item['flight_id']}/{export}").status_code in (200, 409, 422), export
    (listed,) = c.get(f"/api/flights/{item['flight_id']}/media").json()  # the gallery: the run's own shares
    assert listed["risk"]["rule"].startswith("the orthomosaic's run")
    assert listed["risk"]["max_level"] == job["result"]["max_level"]
    assert listed["risk"]["level_shares"] == [job["result"]["level_shares"][str(lv)] for lv in range(6)]
    storage = Storage(settings.files_dir)
    with rasterio.open(tif) as src, rasterio.open(storage.path("image", item["sha256"], ".tif")) as kept:
        assert (kept.crs, kept.transform, kept.count) == (src.crs, src.transform, src.count)
    assert c.get(f"/api/media/{item['id']}/image", params={"size": 256}).status_code == 200  # the gallery preview
    full = c.get(f"/api/media/{item['id']}/image")  # no full-size JPEG of an orthomosaic: its largest preview
    assert full.status_code == 200 and Image.open(io.BytesIO(full.content)).size == (2048, 1365)
    for url in ("layers/risk.png", "data/classes.png"):  # its layers are tiles, not whole PNGs
        r = c.get(f"/api/media/{item['id']}/{url}")
        assert r.status_code == 409 and "tiles" in r.json()["detail"], (url, r.text)
    assert c.get(f"/api/media/{item['id']}/landing-zones").status_code == 409


def test_tiles_at_the_largest_zoom_are_the_cogs_pixels_in_the_palettes(ortho_run):
    c, settings, tif, item, _ = ortho_run
    storage = Storage(settings.files_dir)
    top = max_zoom(W, H)
    assert top == 4
    pred_id = c.get(f"/api/media/{item['id']}").json()["prediction"]["id"]
    for layer, colour in (("class", colorize_classes), ("risk", colorize_levels),
                          ("confidence", lambda q: confidence_heatmap(q.astype(np.float32) / 255))):
        with rasterio.open(orthomosaics.output_path(storage, _row(item), pred_id, layer)) as cog:
            assert (cog.width, cog.height) == (W, H) and cog.overviews(1)
            for x, y in ((4, 3), (11, 7)):  # an inner tile and the bottom-right edge tile
                got = _tile(c, item["id"], layer, top, x, y)
                assert got.shape == (TILE, TILE, 4)
                w, h = min(TILE, W - x * TILE), min(TILE, H - y * TILE)
                values = cog.read(1, window=((y * TILE, y * TILE + h), (x * TILE, x * TILE + w)))
                want = colour(values)
                seen = values != 255 if layer != "confidence" else np.ones_like(values, bool)
                assert (got[:h, :w, 3][seen] == 255).all() and (got[:h, :w, 3][~seen] == 0).all()
                assert (got[:h, :w, :3][seen] == want[seen]).all(), layer
                assert (got[h:, :, 3] == 0).all() and (got[:, w:, 3] == 0).all()  # past the raster's edge
    with rasterio.open(tif) as src:
        rgb = src.read((1, 2, 3), window=((768, 1024), (1024, 1280))).transpose(1, 2, 0)
    got = _tile(c, item["id"], "image", top, 4, 3)
    assert (got[..., :3] == rgb).all() and (got[..., 3] == 255).all()
    corner = _tile(c, item["id"], "risk", top, 0, 0)
    assert (corner[..., 3] == 0).all(), "outside the mosaic (its alpha) is transparent"


def _row(item: dict):
    from app import models

    return models.Media(id=item["id"], sha256=item["sha256"], width=item["width"], height=item["height"])


def test_low_zoom_tiles_cover_the_raster_and_tiles_outside_are_404(ortho_run):
    c, _, _, item, _ = ortho_run
    whole = _tile(c, item["id"], "risk", 0, 0, 0)  # 3000 x 2000 at 1/16: 188 x 125 px
    assert (whole[:125, :188, 3] > 0).any() and (whole[126:, :, 3] == 0).all() and (whole[:, 189:, 3] == 0).all()
    for z, x, y in ((0, 1, 0), (0, 0, 1), (4, 12, 0), (4, 0, 8), (5, 0, 0), (-1, 0, 0), (2, -1, 0)):
        r = c.get(f"/api/media/{item['id']}/tiles/risk/{z}/{x}/{y}.png")
        assert r.status_code == 404 and "outside" in r.json()["detail"], (z, x, y, r.text)
    assert c.get(f"/api/media/{item['id']}/tiles/probs/0/0/0.png").status_code == 422


def test_tiles_revalidate_by_etag_and_follow_the_media_permission(ortho_run):
    c, _, _, item, _ = ortho_run
    url = f"/api/media/{item['id']}/tiles/image/2/1/1.png"
    first = c.get(url)
    assert first.headers["cache-control"].startswith("public") and "immutable" in first.headers["cache-control"]
    assert c.get(url, headers={"If-None-Match": first.headers["etag"]}).status_code == 304
    risk = c.get(f"/api/media/{item['id']}/tiles/risk/2/1/1.png")
    assert risk.headers["cache-control"] == "no-cache"
    assert c.get(url, headers={"Authorization": f"Bearer {bearer('regulator')['Authorization'][7:]}"}).status_code \
        == 200
    assert httpx.get(c.base_url.join(url)).status_code == 401


def test_a_photo_has_no_tiles_and_bad_geotiffs_are_refused_by_name(settings, tmp_path):
    with LiveServer(replace(settings, ortho_min_pixels=0, max_ortho_pixels=500_000)) as server, \
            httpx.Client(base_url=server.url, timeout=60, headers=bearer("analyst")) as c:
        flight = c.post("/api/flights", json={"name": "bad"}).json()["id"]
        (photo,) = c.post(f"/api/flights/{flight}/media",
                          files=[("files", ("a.jpg", encode(synthetic_rgb()), "image/jpeg"))]).json()
        r = c.get(f"/api/media/{photo['id']}/tiles/image/0/0/0.png")
        assert r.status_code == 404 and "not an orthomosaic" in r.json()["detail"]
        deep = tmp_path / "deep.tif"
        with rasterio.open(deep, "w", driver="GTiff", width=300, height=200, count=3, dtype="uint16",
                           crs="EPSG:32633", transform=from_origin(390_000, 5_820_000, 0.05, 0.05)) as dst:
            dst.write(np.zeros((3, 200, 300), np.uint16))
        big = write_ortho(tmp_path / "big.tif", 1000, 600)
        r = c.post(f"/api/flights/{flight}/media", files=[("files", ("deep.tif", deep.read_bytes(), "image/tiff")),
                                                         ("files", ("big.tif", big.read_bytes(), "image/tiff"))])
        assert r.status_code == 422, r.text
        errors = [i["error"] for i in r.json()["items"]]
        assert "deep.tif: uint16 samples" in errors[0]
        assert "big.tif: 1000x600 is 0.6 Mpx, over the orthomosaic limit of 0.5 Mpx" in errors[1]
        assert not list((settings.files_dir / "image").rglob("*.tmp")), "a refused orthomosaic leaves nothing"


def _raw_tiff(path, width: int, height: int, crs: str | None = "EPSG:32633"):
    """An uncompressed RGB TIFF (georeferenced unless ``crs`` is None), written strip by strip."""
    geo = {"crs": crs, "transform": from_origin(390_000, 5_820_000, 0.05, 0.05)} if crs else {}
    with rasterio.open(path, "w", driver="GTiff", width=width, height=height, count=3, dtype="uint8",
                       **geo) as dst:
        for row in range(0, height, 500):
            h = min(500, height - row)
            y, x = np.mgrid[row:row + h, 0:width]
            dst.write(np.stack([x % 256, y % 256, (x + y) % 256]).astype(np.uint8),
                      window=((row, row + h), (0, width)))
    return path


def test_an_orthomosaic_upload_is_streamed_to_disk_past_the_image_limit(settings, tmp_path):
    from tests.web.test_body_limits import RssPeak

    raw = _raw_tiff(tmp_path / "raw.tif", 6000, 4000)  # 72 MB, 9 times the tests' 8 MB image limit
    plain = _raw_tiff(tmp_path / "plain.tif", 3000, 1000, crs=None)  # 9 MB, no georeference: an image
    with LiveServer(replace(settings, model=tmp_path / "absent.onnx")) as server, \
            httpx.Client(base_url=server.url, timeout=120, headers=bearer("analyst")) as c:
        flight = c.post("/api/flights", json={"name": "raw"}).json()["id"]
        with RssPeak() as rss, raw.open("rb") as f:
            r = c.post(f"/api/flights/{flight}/media", files=[("files", ("raw.tif", f, "image/tiff"))])
        assert r.status_code == 200, r.text
        (item,) = r.json()
        assert item["kind"] == "ortho" and item["size_bytes"] == raw.stat().st_size
        assert rss.peak < 45, f"server memory grew by {rss.peak:.0f} MB for a {raw.stat().st_size / 1e6:.0f} MB upload"
        r = c.post(f"/api/flights/{flight}/media", files=[("files", ("plain.tif", plain.read_bytes(), "image/tiff"))])
        assert r.status_code == 422 and "plain.tif: larger than the upload limit of 8.0 MB" in r.text


def _poll(c, job_id: int, until, timeout: float = 120.0) -> dict:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        job = c.get(f"/api/jobs/{job_id}").json()
        if until(job):
            return job
        time.sleep(0.05)
    raise AssertionError(f"job {job_id}: {job}")


def test_an_ortho_job_counts_its_windows_and_a_cancel_stops_it_at_one(settings, tmp_path):
    tif = write_ortho(tmp_path / "c.tif", 3000, 2000)
    with LiveServer(replace(settings, ortho_window_px=256)) as server, \
            httpx.Client(base_url=server.url, timeout=60, headers=bearer("analyst")) as c:
        flight = c.post("/api/flights", json={"name": "cancel"}).json()["id"]
        with tif.open("rb") as f:
            (item,) = c.post(f"/api/flights/{flight}/media", files=[("files", ("c.tif", f, "image/tiff"))]).json()
        job_id = item["prediction"]["job"]["id"]
        running = _poll(c, job_id, lambda j: (j["stage"] or "").startswith("window "))
        assert running["status"] == "running" and running["stage"].endswith(" of 96")  # 12 x 8 windows of 256 px
        assert c.post(f"/api/jobs/{job_id}/cancel").status_code == 200
        job = _poll(c, job_id, lambda j: j["status"] not in ("running", "cancelling"))
        assert job["status"] == "cancelled" and job["stage"].startswith("cancelled after window "), job
        done = int(job["stage"].split()[3])
        assert done < 96
        storage = Storage(settings.files_dir)
        assert not list(storage.root.joinpath("ortho").rglob(f"{item['sha256']}_*-*")), "no layer COG is kept"
        assert not list(settings.temp_dir.glob("ortho-*")), "the run's folder is removed"
        assert c.get(f"/api/media/{item['id']}/tiles/risk/0/0/0.png").status_code == 409
        assert c.get(f"/api/media/{item['id']}/tiles/image/0/0/0.png").status_code == 200
