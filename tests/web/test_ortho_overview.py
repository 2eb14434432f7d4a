"""An orthomosaic on the flight map, through a real server: two GeoTIFFs the test writes, at 1.8 cm/px (inside the tiny
model card's validated 0.5-8 cm/px) and at 10 cm/px (outside), are uploaded and run by their ortho jobs. Each run's
validated-domain check is the photos' rule and wording, its score the confidence COG's overview's (recomputed here
from the COG); the small risk overview (the report's; the map's hover preview) is the risk COG's overview level in
the risk palette, the worst level of each block (recomputed here block by block), and the overlay draws it over the
image; a 409 while no run finished, bad sizes and tables refused; the run's probable objects are on export.geojson
through the transform."""

from __future__ import annotations

import io
from contextlib import contextmanager
from dataclasses import replace

import httpx
import numpy as np
import pytest
import rasterio
from PIL import Image

from app.geo.raster import read_georeference
from app.ml.processing import fit_longest
from app.risk.decision import UNCERTAIN_BASE
from app.risk.render import colorize_levels
from app.services import orthomosaics
from app.storage import Storage
from tests.geo.test_geo_orthomosaic import write_ortho
from tests.web.conftest import LiveServer, bearer, make_settings, wait_job

W, H = 1200, 800


def _upload(c, flight: int, path, name: str) -> dict:
    with path.open("rb") as f:
        r = c.post(f"/api/flights/{flight}/media", files=[("files", (name, f, "image/tiff"))])
    assert r.status_code == 200, r.text
    (item,) = r.json()
    assert item["kind"] == "ortho", item
    return item


@contextmanager
def unrun_ortho(settings, tmp_path, flight_name: str):
    """(client, flight id, media item) of an orthomosaic uploaded to a server without a model: its ortho job can
    never finish, so it has no finished run."""
    tif = write_ortho(tmp_path / "queued.tif", 600, 400)
    with LiveServer(replace(settings, ortho_min_pixels=0, model=tmp_path / "absent.onnx")) as server, \
            httpx.Client(base_url=server.url, timeout=60, headers=bearer("analyst")) as c:
        flight = c.post("/api/flights", json={"name": flight_name}).json()["id"]
        yield c, flight, _upload(c, flight, tif, "queued.tif")


@pytest.fixture(scope="module")
def runs(tmp_path_factory, template_db, tiny_model):
    """A live server with a flight of two orthomosaics (1.8 and 10 cm/px) run by their ortho jobs."""
    base = tmp_path_factory.mktemp("overview")
    settings = replace(make_settings(base / "data", template_db, tiny_model), ortho_min_pixels=0)
    inside = write_ortho(base / "inside.tif", W, H, gsd=0.018)
    outside = write_ortho(base / "outside.tif", W, H, gsd=0.10)
    with LiveServer(settings) as server, httpx.Client(base_url=server.url, timeout=60,
                                                      headers=bearer("analyst")) as c:
        flight = c.post("/api/flights", json={"name": "orthos"}).json()["id"]
        items = {name: _upload(c, flight, path, f"{name}.tif") for name, path in (("inside", inside),
                                                                                  ("outside", outside))}
        for item in items.values():
            assert wait_job(c.get, item["prediction"]["job"]["id"], timeout=300)["status"] == "done"
        yield c, settings, flight, items, {"inside": inside, "outside": outside}


def _media(c, item: dict) -> dict:
    return c.get(f"/api/media/{item['id']}").json()


def _overview_level(path, width: int, height: int) -> tuple[np.ndarray, bool]:
    """(the COG's smallest overview at least width x height, else the raster; whether it is an overview), read by
    rasterio here (not through app.geo)."""
    with rasterio.open(path) as src:
        factors = src.overviews(1)
        fits = [i for i, f in enumerate(factors) if -(-src.width // f) >= width and -(-src.height // f) >= height]
        if not fits:
            return src.read(1), False
    with rasterio.open(path, overview_level=fits[-1]) as level:
        return level.read(1), True


def test_the_domain_check_of_a_run_is_the_photos_rule_on_its_transform_gsd(runs):
    c, settings, flight, items, _ = runs
    storage = Storage(settings.files_dir)
    checks = {}
    for name, item in items.items():
        pred = _media(c, item)["prediction"]
        domain = checks[name] = pred["domain"]
        assert pred["scale"]["gsd_source"] == "geotransform"
        # the score: 1 - mean confidence over the seen cells of the confidence COG's overview (<= 1024 px)
        w, h = fit_longest(W, H, 1024)
        conf, _ = _overview_level(orthomosaics.output_path(storage, _row(item), pred["id"], "confidence"), w, h)
        ids, _ = _overview_level(orthomosaics.output_path(storage, _row(item), pred["id"], "class"), w, h)
        seen = ids != 255
        assert 0 < seen.mean() < 1  # the alpha corner is outside the mosaic
        assert domain["score"] == pytest.approx(1 - conf[seen].mean() / 255, abs=1e-4)
        assert domain["threshold"] is None and domain["score_from"].startswith("the confidence COG's")
    assert checks["inside"]["in_domain"] is True and checks["inside"]["reasons"] == []
    assert checks["inside"]["summary"] == "within the validated domain (the model card sets no uncertainty threshold)"
    assert checks["outside"]["in_domain"] is False
    assert checks["outside"]["reasons"][0] == "GSD 10 cm/px outside the validated range"
    assert checks["outside"]["summary"].startswith("outside the validated domain: GSD 10 cm/px outside the validated "
                                                   "range")
    outside = c.get(f"/api/flights/{flight}/media", params={"domain": "outside"}).json()  # the gallery's filter
    assert [m["id"] for m in outside] == [items["outside"]["id"]]
    fc = c.get(f"/api/flights/{flight}/export.geojson").json()  # the flight map's popup reads it there
    feet = {f["properties"]["media_id"]: f["properties"] for f in fc["features"]
            if f["properties"]["kind"] == "footprint"}
    for name, item in items.items():
        assert feet[item["id"]]["domain"] == {"in_domain": checks[name]["in_domain"],
                                              "summary": checks[name]["summary"]}
        assert feet[item["id"]]["media_kind"] == "ortho"


def _row(item: dict):
    from app import models

    return models.Media(id=item["id"], sha256=item["sha256"], width=item["width"], height=item["height"])


def _png(r: httpx.Response) -> np.ndarray:
    assert r.status_code == 200, r.text
    assert r.headers["content-type"] == "image/png" and r.headers["etag"]
    return np.asarray(Image.open(io.BytesIO(r.content)).convert("RGBA"))


def _severity(v: np.ndarray) -> np.ndarray:
    """Probable L above uncertain L above uncertain L-1 ...; nodata lowest (the worst level of a block wins)."""
    v = v.astype(np.int32)
    return np.where(v == 255, -1, np.where(v >= UNCERTAIN_BASE, 2 * (v - UNCERTAIN_BASE), 2 * v + 1))


@pytest.mark.parametrize("size", [256, 1024])
def test_the_risk_overview_is_the_risk_cogs_overview_worst_level_per_block(runs, size):
    c, settings, _, items, _ = runs
    item = items["inside"]
    pred_id = _media(c, item)["prediction"]["id"]
    got = _png(c.get(f"/api/media/{item['id']}/layers/risk.png", params={"size": size}))
    w, h = fit_longest(W, H, size)
    assert got.shape == (h, w, 4)
    cog = orthomosaics.output_path(Storage(settings.files_dir), _row(item), pred_id, "risk")
    level, overview = _overview_level(cog, w, h)
    assert overview == (size == 256)  # 1200 x 800 has one overview, 600 x 400: a 1024 px view reads the raster
    lh, lw = level.shape
    want = np.full((h, w), 255, np.uint8)
    rank = _severity(level)
    for r in range(h):
        for k in range(w):
            block = (slice(r * lh // h, (r + 1) * lh // h), slice(k * lw // w, (k + 1) * lw // w))
            want[r, k] = level[block].ravel()[np.argmax(rank[block].ravel())]
    seen = want != 255
    assert (got[..., 3][seen] == 255).all() and (got[..., 3][~seen] == 0).all()
    assert not seen[:h // 6, :w // 6].any(), "the corner outside the mosaic is transparent"
    assert (got[..., :3][seen] == colorize_levels(want)[seen]).all()
    present = {int(v) for v in np.unique(level) if v != 255}
    assert {int(v) for v in np.unique(want) if v != 255} <= present
    assert max(present, key=lambda v: _severity(np.array([v]))[0]) in set(np.unique(want).tolist()), \
        "the worst value of the overview is in the view"
    etag = c.get(f"/api/media/{item['id']}/layers/risk.png", params={"size": size}).headers["etag"]
    assert c.get(f"/api/media/{item['id']}/layers/risk.png", params={"size": size},
                 headers={"If-None-Match": etag}).status_code == 304


def test_the_overlay_draws_the_risk_overview_over_the_image_and_bad_asks_are_refused(runs):
    c, _, _, items, paths = runs
    item = items["outside"]
    over = _png(c.get(f"/api/media/{item['id']}/layers/overlay.png", params={"size": 256}))
    risk = _png(c.get(f"/api/media/{item['id']}/layers/risk.png", params={"size": 256}))
    assert over.shape == risk.shape == (171, 256, 4)
    seen = risk[..., 3] == 255
    assert (over[..., 3] == risk[..., 3]).all()
    with rasterio.open(paths["outside"]) as src:  # the image's mean colour under the risk's, half and half
        rgb = src.read((1, 2, 3), out_shape=(3, 171, 256), resampling=rasterio.enums.Resampling.average)
    blend = (rgb.transpose(1, 2, 0).astype(float) + risk[..., :3]) / 2
    assert np.abs(over[..., :3][seen] - blend[seen]).mean() < 12
    for params, status, words in (({}, 409, "tiles"), ({"size": 2000}, 422, "up to 1024"),
                                  ({"size": 256, "table": 1}, 422, "default risk table")):
        r = c.get(f"/api/media/{item['id']}/layers/risk.png", params=params)
        assert r.status_code == status and words in r.json()["detail"], (params, r.text)
    r = c.get(f"/api/media/{item['id']}/layers/class.png", params={"size": 256})
    assert r.status_code == 409 and "tiles" in r.json()["detail"]


def test_a_run_not_finished_is_a_409_that_says_so(settings, tmp_path):
    with unrun_ortho(settings, tmp_path, "queued") as (c, _, item):
        r = c.get(f"/api/media/{item['id']}/layers/overlay.png", params={"size": 256})
        assert r.status_code == 409 and "no finished run of this orthomosaic yet" in r.json()["detail"], r.text


def test_the_runs_probable_objects_are_on_the_flight_export_through_the_transform(runs):
    c, _, flight, items, paths = runs
    fc = c.get(f"/api/flights/{flight}/export.geojson").json()
    for name, item in items.items():
        job = c.get(f"/api/jobs/{_media(c, item)['prediction']['job']['id']}").json()
        kept = job["result"]["probable_objects"]
        points = [f for f in fc["features"] if f["properties"]["kind"] == "probable_object"
                  and f["properties"]["media_id"] == item["id"]]
        assert kept and len(points) == len(kept)  # (the tiny model finds vehicles on these rasters)
        lons, lats = read_georeference(paths[name]).pixel_to_wgs84([o["x"] for o in kept], [o["y"] for o in kept])
        np.testing.assert_allclose([p["geometry"]["coordinates"] for p in points], np.c_[lons, lats], atol=1e-7)
        for p in points:
            if name == "outside" and p["properties"]["object"] == "person":
                assert p["properties"]["expected"] is None and "not assessable here" in p["properties"]["count_note"]
    assert fc["properties"]["probable_objects"]["listed"] == sum(
        f["properties"]["kind"] == "probable_object" for f in fc["features"])
