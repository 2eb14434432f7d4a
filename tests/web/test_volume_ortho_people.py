"""An orthomosaic's people inside the operational volume (issue 37 item 5), through a real server (uvicorn on
loopback, real SQLite) running the shipped model: a 1200 x 800 px GeoTIFF at 1.8 cm/px (an alpha corner outside
the mosaic) run by its ortho job, whose stored result keeps the people grid (512 px blocks: 3 x 2). With a volume
over the raster's left 600 px (and 10 m beyond its other edges) the report's orthomosaic row counts the people of
the blocks inside: the first column whole, 88 / 512 of the second, none of the third, by hand from the stored grid;
with a volume over all of it, the whole mosaic's expected people on its whole seen ground; with one beside it, no
one and "no cell inside"; a run whose result has no grid (made before runs kept one) keeps the "not counted" text."""

from __future__ import annotations

from dataclasses import replace
from types import SimpleNamespace

import httpx
import pytest

from app import models
from app.db import make_engine, make_session_factory
from app.geo.footprint import WGS84, transformer
from app.geo.raster import read_georeference
from app.ml.shipped import resolve_model
from app.risk.density import FOOTPRINT_RANGE_M2, PERSON_FOOTPRINT_M2
from tests.geo.test_geo_orthomosaic import write_ortho
from tests.geo.test_geo_volume import kml
from tests.web.conftest import LiveServer, bearer, make_settings, wait_job
from tests.web.test_ortho_overview import _upload

W, H, GSD = 1200, 800, 0.018
CORNER = (W // 5) * (H // 5)  # the alpha corner's pixels: outside the mosaic, in block (0, 0)


@pytest.fixture(scope="module")
def site(tmp_path_factory, template_db):
    base = tmp_path_factory.mktemp("ortho-volume-people")
    settings = replace(make_settings(base / "data", template_db, resolve_model()), ortho_min_pixels=0)
    path = write_ortho(base / "site.tif", W, H, gsd=GSD)
    with LiveServer(settings) as server, httpx.Client(base_url=server.url, timeout=120,
                                                      headers=bearer("analyst")) as c:
        flight = c.post("/api/flights", json={"name": "ortho people"}).json()["id"]
        item = _upload(c, flight, path, "site.tif")
        job_id = item["prediction"]["job"]["id"]
        assert wait_job(c.get, job_id, timeout=300)["status"] == "done"
        yield SimpleNamespace(c=c, settings=settings, flight=flight, item=item, job_id=job_id,
                              geo=read_georeference(path))


def _put_volume(s, x0: float, y0: float, x1: float, y1: float) -> None:
    """The flight's volume: the rectangle between raster pixels (x0, y0) and (x1, y1), as lon/lat KML."""
    a, _, ox, _, e, oy = s.geo.transform[:6]
    xs, ys = [ox + a * x for x in (x0, x1, x1, x0, x0)], [oy + e * y for y in (y0, y0, y1, y1, y0)]
    lon, lat = transformer(s.geo.crs, WGS84).transform(xs, ys)
    r = s.c.put(f"/api/flights/{s.flight}/volume",
                files={"file": ("buffer.kml", kml(list(zip(lon, lat))), "application/xml")})
    assert r.status_code == 200, r.text


def _volume(s) -> tuple[dict, dict, dict]:
    """(the volume section's figures, the orthomosaic's row in it, the orthomosaic's report item)."""
    report = s.c.get(f"/api/flights/{s.flight}/report.json").json()
    v = report["sora"]["volume"]["integrity"]
    (row,) = v["images"]
    (item,) = report["media"]
    assert row["media_id"] == item["id"] == s.item["id"]
    return v, row, item


def _result(s) -> dict:
    return s.c.get(f"/api/jobs/{s.job_id}").json()["result"]


def test_a_volume_over_half_counts_the_people_of_the_blocks_inside(site):
    s = site
    grid = _result(s)["people_grid"]
    assert (grid["block_px"], grid["rows"], grid["cols"]) == (512, 2, 3)
    assert grid["seen_px"] == [[512 * 512 - CORNER, 512 * 512, 176 * 512], [288 * 512, 288 * 512, 176 * 288]]
    person = grid["person_m2"]
    _put_volume(s, -10 / GSD, -10 / GSD, W / 2, H + 10 / GSD)  # the left 600 px and 10 m beyond
    v, row, item = _volume(s)
    share = (W / 2 - 512) / 512  # of the second column's blocks: all their cells are seen
    person_m2 = person[0][0] + person[1][0] + share * (person[0][1] + person[1][1])
    assert item["people"]["people"] > 0, "the test needs people on the mosaic"
    assert row["people"] == pytest.approx(person_m2 / PERSON_FOOTPRINT_M2, abs=0.005 + 1e-9)
    assert row["people_low"] == pytest.approx(person_m2 / FOOTPRINT_RANGE_M2[1], abs=0.005 + 1e-9)
    assert row["people_high"] == pytest.approx(person_m2 / FOOTPRINT_RANGE_M2[0], abs=0.005 + 1e-9)
    assert row["people_low"] <= row["people"] <= row["people_high"]
    assert row["people"] < item["people"]["people"]  # the whole mosaic's count is not the volume's
    area_km2 = (W / 2 * H - CORNER) * GSD ** 2 / 1e6
    assert row["area_km2"] == pytest.approx(area_km2, rel=1e-7)  # the run's GSD: the transform's, in metres
    assert row["density_per_km2"] == pytest.approx(person_m2 / PERSON_FOOTPRINT_M2 / area_km2, rel=1e-7)
    assert row["blocks"] == {"inside": 2, "crossed": 2, "of": 6}
    assert "spread evenly over the block's seen cells" in row["basis"] and "512 x 512 px block" in row["basis"]
    assert "excluded" not in row
    assert v["people"]["images"] == 1 and v["people"]["people"] == row["people"]
    assert "spread evenly" in v["people"]["method"]
    assert not any("not counted" in line for line in v["not_seen"])
    html = s.c.get(f"/api/flights/{s.flight}/report.html").text
    assert f"{row['people']:.1f} <span" in html and "spread evenly over the block" in html


def test_a_volume_over_all_of_it_counts_the_whole_mosaic(site):
    s = site
    _put_volume(s, -20, -20, W + 20, H + 20)
    _, row, item = _volume(s)
    whole = _result(s)["expected_people"]
    assert (row["people"], row["people_low"], row["people_high"]) == pytest.approx(
        (whole["expected"], whole["low"], whole["high"]), abs=0.01)
    assert item["people"]["people"] == whole["expected"]
    assert row["area_km2"] == pytest.approx(whole["seen_km2"], rel=1e-9)
    person_m2 = sum(map(sum, _result(s)["people_grid"]["person_m2"]))
    assert row["density_per_km2"] == pytest.approx(person_m2 / PERSON_FOOTPRINT_M2 / whole["seen_km2"], rel=1e-9)
    assert row["blocks"] == {"inside": 6, "crossed": 0, "of": 6}


def test_a_volume_beside_it_counts_no_one(site):
    s = site
    _put_volume(s, W + 100, 0, W + 600, H)
    v, row, _ = _volume(s)
    assert row["inside_share"] == 0 and row["people"] is None
    assert row["excluded"] == "no cell of the ground its run saw lies inside the volume"
    assert v["people"]["images"] == 0 and v["people"]["people"] == 0
    assert "no analysed image of this report overlaps the volume" in v["not_seen"]


def _set_result(s, result: dict) -> None:
    """The ortho job's stored result (a real write)."""
    engine = make_engine(s.settings.database_url)
    try:
        with make_session_factory(engine)() as session:
            session.get(models.Job, s.job_id).result = result
            session.commit()
    finally:
        engine.dispose()


def test_a_run_without_the_grid_keeps_its_people_not_counted(site):
    s = site
    result = _result(s)
    _put_volume(s, -10 / GSD, -10 / GSD, W / 2, H + 10 / GSD)
    _set_result(s, {k: v for k, v in result.items() if k != "people_grid"})
    try:
        v, row, item = _volume(s)
    finally:
        _set_result(s, result)
    assert item["people"]["people"] == result["expected_people"]["expected"]  # its section still has them
    assert row["people"] is None and "not counted" in row["excluded"] and "before" in row["excluded"]
    assert v["people"]["images"] == 0
    assert any(line.startswith("site.tif: inside the volume, but people are not counted") for line in v["not_seen"])
