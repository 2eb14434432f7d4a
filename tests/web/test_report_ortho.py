"""An orthomosaic in its flight's evidence report and risk mosaic (issue 37), through a real server (uvicorn on
loopback, real SQLite, the tiny ONNX model): a GeoTIFF written by ``write_ortho`` at 1.8 cm/px (inside the tiny
card's validated range) with an operational volume over its left half, and one at 10 cm/px (outside) in a flight
of its own, run by their ortho jobs. (The tiny model's runs find no landing zone on these rasters, so two zones,
one in each half, are written into the 1.8 cm run's stored result, a real write, to follow them through the
report and the volume.) The report's JSON has each orthomosaic's section with its run's stored
figures (checked against the job's result and the prediction, and recounted from the risk COG itself), the
sha256 of its COGs, "not assessable here" outside the domain; the volume's coverage counts the ground the run saw
(not its bounds: the alpha corner is no coverage); the HTML shows the section, the PDF builds; export.tif's cells
over the orthomosaic are the worst level of the COG cells they cover, at the default grid and at a coarser one
read from an overview, and a grid over the cap is a 422 naming a resolution that fits; a run not finished is
said, never a 500."""

from __future__ import annotations

import hashlib
import json
from dataclasses import replace
from types import SimpleNamespace

import httpx
import numpy as np
import pytest
import rasterio
from rasterio.io import MemoryFile

from app import models
from app.db import make_engine, make_session_factory
from app.geo.footprint import WGS84, transformer
from app.geo.raster import read_georeference
from app.reporting.received import report_from_pdf
from app.risk.decision import UNCERTAIN_BASE
from app.services import orthomosaics
from app.storage import Storage
from tests.geo.test_geo_mosaic_ortho import _worst_covered
from tests.geo.test_geo_orthomosaic import write_ortho
from tests.geo.test_geo_volume import kml
from tests.web.conftest import LiveServer, bearer, make_settings, wait_job
from tests.web.test_ortho_overview import _row, _upload, unrun_ortho

W, H, GSD = 1200, 800, 0.018


@pytest.fixture(scope="module")
def site(tmp_path_factory, template_db, tiny_model):
    """A live server; flight ``main``: the 1.8 cm/px orthomosaic (run) with a volume over its left half; flight
    ``outside``: a 10 cm/px one (run)."""
    base = tmp_path_factory.mktemp("ortho-report")
    settings = replace(make_settings(base / "data", template_db, tiny_model), ortho_min_pixels=0)
    paths = {"main": write_ortho(base / "site.tif", W, H, gsd=GSD),
             "outside": write_ortho(base / "far.tif", 600, 400, gsd=0.10)}
    with LiveServer(settings) as server, httpx.Client(base_url=server.url, timeout=120,
                                                      headers=bearer("analyst")) as c:
        flights, items = {}, {}
        for name, path in paths.items():
            flights[name] = c.post("/api/flights", json={"name": f"ortho {name}"}).json()["id"]
            items[name] = _upload(c, flights[name], path, f"{name}.tif")
            assert wait_job(c.get, items[name]["prediction"]["job"]["id"], timeout=300)["status"] == "done"
        geo = read_georeference(paths["main"])
        _add_zones(settings, c, items["main"], geo)
        a, _, x0, _, e, y0 = geo.transform
        ring_m = [(x0 - 10, y0 + 10), (x0 + a * W / 2, y0 + 10), (x0 + a * W / 2, y0 + e * H - 10),
                  (x0 - 10, y0 + e * H - 10)]  # the left half of the raster and 10 m more beyond it
        lon, lat = transformer(geo.crs, WGS84).transform([p[0] for p in ring_m], [p[1] for p in ring_m])
        ring = [(float(p), float(q)) for p, q in zip(lon, lat)]
        r = c.put(f"/api/flights/{flights['main']}/volume",
                  files={"file": ("buffer.kml", kml(ring + ring[:1]), "application/xml")})
        assert r.status_code == 200, r.text
        yield SimpleNamespace(c=c, settings=settings, flights=flights, items=items, paths=paths, geo=geo,
                              ring_m=ring_m)


def _add_zones(settings, c, item: dict, geo) -> None:
    """Two landing zones in the run's stored result: one in the raster's left half, one in its right half."""
    job_id = c.get(f"/api/media/{item['id']}").json()["prediction"]["job"]["id"]
    zones = []
    for x, y in ((W * 0.3, H * 0.6), (W * 0.8, H * 0.5)):
        (lon,), (lat,) = geo.pixel_to_wgs84([x + 0.5], [y + 0.5])
        zones.append({"x": int(x), "y": int(y), "radius_px": 40.0, "radius_m": 0.72, "score": 0.25, "reasons": [],
                      "lon": round(float(lon), 8), "lat": round(float(lat), 8)})
    engine = make_engine(settings.database_url)
    try:
        with make_session_factory(engine)() as session:
            job = session.get(models.Job, job_id)
            job.result = {**job.result, "landing_zones": zones}
            session.commit()
    finally:
        engine.dispose()


def _run(s, name: str) -> tuple[dict, dict]:
    """(the orthomosaic's prediction as the API gives it, its ortho job's stored result)."""
    pred = s.c.get(f"/api/media/{s.items[name]['id']}").json()["prediction"]
    return pred, s.c.get(f"/api/jobs/{pred['job']['id']}").json()["result"]


def _cog(s, name: str, pred_id: int, layer: str):
    return orthomosaics.output_path(Storage(s.settings.files_dir), _row(s.items[name]), pred_id, layer)


def _media_item(report: dict, media_id: int) -> dict:
    (item,) = [m for m in report["media"] if m["id"] == media_id]
    return item


def test_report_json_has_the_orthomosaic_section_with_its_runs_figures(site):
    s = site
    pred, result = _run(s, "main")
    report = s.c.get(f"/api/flights/{s.flights['main']}/report.json").json()
    o = _media_item(report, s.items["main"]["id"])["orthomosaic"]
    assert (o["name"], o["width"], o["height"], o["crs"]) == ("main.tif", W, H, "EPSG:32633")
    assert o["gsd_cm"] == pytest.approx(1.8) and o["transform"][:6] == pytest.approx(list(s.geo.transform))
    run = o["run"]
    assert run["prediction_id"] == pred["id"] and run["model"]["name"] == pred["model_name"]
    assert run["model"]["sha256"] == pred["model_sha256"]
    assert run["risk_table"] == result["risk_table"] and run["decision_rule"] == result["decision_rule"]
    assert run["buffers"] == result["buffers"] and run["windows"] == result["windows"]
    assert [sh["share"] for sh in o["level_shares"]] == [result["level_shares"][str(lv)] for lv in range(6)]
    assert o["max_level"] == result["max_level"]
    with rasterio.open(_cog(s, "main", pred["id"], "risk")) as src:  # recounted on the COG at full resolution
        levels = src.read(1)
    seen = levels != 255
    assert run["seen_share"] == pytest.approx(seen.mean())
    for sh in o["level_shares"]:
        assert sh["share"] == pytest.approx((levels == sh["level"]).sum() / seen.sum(), abs=1e-12)
    assert o["uncertain_share"] == pytest.approx((levels[seen] > UNCERTAIN_BASE).mean(), abs=1e-9)
    treated = np.where(levels[seen] > UNCERTAIN_BASE, levels[seen] - UNCERTAIN_BASE, levels[seen])
    assert o["max_level"] == int(treated.max())
    assert o["domain"]["in_domain"] is True and o["domain"]["summary"] == pred["domain"]["summary"]
    zones = result["landing_zones"]
    assert o["landing_zones"]["count"] == len(zones) > 0
    for rank, (z, want) in enumerate(zip(o["landing_zones"]["top"], zones), 1):
        assert z["rank"] == rank and (z["lon"], z["lat"], z["x"], z["y"]) == (want["lon"], want["lat"], want["x"],
                                                                               want["y"])
    objects = result["probable_objects"]
    po = o["probable_objects"]
    assert po["people"] + po["vehicles"] == len(objects) > 0
    lons, lats = s.geo.pixel_to_wgs84([ob["x"] for ob in objects[:len(po["listed"])]],
                                      [ob["y"] for ob in objects[:len(po["listed"])]])
    np.testing.assert_allclose([(ob["lon"], ob["lat"]) for ob in po["listed"]], np.c_[lons, lats], atol=1e-7)
    people = result["expected_people"]
    assert o["people"]["people"] == people["expected"] and o["people"]["area_km2"] == people["seen_km2"]
    assert (o["people"]["low"], o["people"]["high"]) == (people["low"], people["high"])
    assert o["overview"].startswith("data:image/png;base64,")
    for layer, f in o["provenance"]["cogs"].items():
        path = _cog(s, "main", pred["id"], layer)
        assert f["sha256"] == hashlib.sha256(path.read_bytes()).hexdigest() and f["bytes"] == path.stat().st_size
    assert o["provenance"]["image_sha256"] == s.items["main"]["sha256"]
    assert [u["sha256"] for u in report["models_used"]] == [pred["model_sha256"]]
    assert report["people_density"]["images"] == 1  # its expected people count in the flight's density
    assert report["people_density"]["people"] == pytest.approx(people["expected"])


def test_out_of_domain_orthomosaic_counts_no_one(site):
    s = site
    pred, result = _run(s, "outside")
    report = s.c.get(f"/api/flights/{s.flights['outside']}/report.json").json()
    o = _media_item(report, s.items["outside"]["id"])["orthomosaic"]
    assert o["domain"]["in_domain"] is False and "GSD 10 cm/px outside the validated range" in o["domain"]["summary"]
    assert o["people"] == {"people": None, "excluded": "outside the model's validated domain: not assessable here"}
    assert result["expected_people"]["expected"] is not None  # the windows counted; the report does not use it
    for ob in o["probable_objects"]["listed"]:
        if ob["object"] == "person":
            assert ob["expected"] is None and "not assessable here" in ob["count_note"]
    assert report["people_density"]["images"] == 0 and report["people_density"]["density_per_km2"] is None


def test_the_volume_counts_the_ground_the_run_saw_not_its_bounds(site):
    s = site
    report = s.c.get(f"/api/flights/{s.flights['main']}/report.json").json()
    v = report["sora"]["volume"]["integrity"]
    area = (W * GSD / 2 + 10) * (H * GSD + 20)
    assert v["area_m2"] == pytest.approx(area, rel=0.002)
    half = W * H / 2 * GSD ** 2
    corner = (W // 5) * (H // 5) * GSD ** 2  # the alpha corner: outside the mosaic, not seen
    band = (W // 5 + H // 5) * GSD * GSD  # the seen extent shrinks by one overview cell (here 1.8 cm) at its edge
    assert half - corner - 1.5 * band <= v["covered_m2"] <= half - corner + 0.002 * half
    assert v["covered_share"] == pytest.approx(v["covered_m2"] / v["area_m2"], abs=1e-3)  # areas: to 0.1 m²
    (row,) = v["images"]
    assert row["media_id"] == s.items["main"]["id"] and "not its bounds" in row["extent"]
    assert row["people_low"] <= row["people"] <= row["people_high"]  # from the run's people grid (its left half)
    assert "spread evenly over the block's seen cells" in row["basis"]
    assert row["inside_share"] == pytest.approx((half - corner) / (2 * half - corner), abs=0.003)
    _, result = _run(s, "main")
    left = [z for z in result["landing_zones"] if z["x"] < W / 2]
    assert row["zones_inside"] == len(left) == len(v["landing_zones"]) == 1
    assert (v["landing_zones"][0]["lon"], v["landing_zones"][0]["lat"]) == (left[0]["lon"], left[0]["lat"])
    assert not any("not counted" in line for line in v["not_seen"])


def test_report_html_shows_the_section(site):
    s = site
    pred, result = _run(s, "main")
    html = s.c.get(f"/api/flights/{s.flights['main']}/report.html").text
    mid = s.items["main"]["id"]
    assert f'id="ortho-{mid}"' in html and "Orthomosaic main.tif: 1200×800 px" in html
    assert "CRS EPSG:32633 · GSD 1.8 cm/px (from the geotransform)" in html
    assert f"{100 * result['level_shares']['0']:.2f}%" in html
    assert pred["domain"]["summary"] in html
    z = result["landing_zones"][0]
    assert f"{z['lat']:.6f}, {z['lon']:.6f}" in html
    cog = _cog(s, "main", pred["id"], "risk")
    assert hashlib.sha256(cog.read_bytes()).hexdigest() in html
    assert f"Max level present {result['max_level']}" in html


@pytest.mark.pdf
def test_report_pdf_builds_with_the_section(site):
    pytest.importorskip("weasyprint")
    s = site
    r = s.c.get(f"/api/flights/{s.flights['main']}/report.pdf")
    assert r.status_code == 200, r.text
    assert r.headers["content-type"] == "application/pdf" and r.content.startswith(b"%PDF")
    embedded = report_from_pdf(r.content)  # the signed report the PDF carries
    assert _media_item(embedded, s.items["main"]["id"])["orthomosaic"]["run"] is not None


def _export(s, name: str, **params) -> tuple[np.ndarray, dict, rasterio.Affine, str]:
    r = s.c.get(f"/api/flights/{s.flights[name]}/export.tif", params=params)
    assert r.status_code == 200, r.text
    with MemoryFile(r.content) as mem, mem.open() as src:
        return src.read(1), src.tags(), src.transform, src.crs.to_string()


@pytest.mark.parametrize("resolution, factor", [(None, 1), (0.05, 2)])
def test_export_tif_cells_over_the_ortho_are_the_worst_of_the_cog_cells_they_cover(site, resolution, factor):
    s = site
    pred, _ = _run(s, "main")
    grid, tags, transform, crs = _export(s, "main", **({"resolution_m": resolution} if resolution else {}))
    assert crs == "EPSG:32633" and json.loads(tags["GROUNDRISK_MEDIA"]) == [s.items["main"]["id"]]
    assert transform.a == pytest.approx(resolution or GSD)
    read = json.loads(tags["GROUNDRISK_ORTHO_READ"])[str(s.items["main"]["id"])]
    assert read["factor"] == factor
    path = _cog(s, "main", pred["id"], "risk")
    with rasterio.open(path, overview_level=read["overview"]) if read["overview"] is not None \
            else rasterio.open(path) as src:
        values, cog_transform = src.read(1), src.transform
    mosaic = SimpleNamespace(grid=grid, height=grid.shape[0], width=grid.shape[1], transform=transform)
    overlapped = _worst_covered(mosaic, values, cog_transform, 1e-6)
    touched = _worst_covered(mosaic, values, cog_transform, -1e-6)
    same = (grid == overlapped) | (grid == touched)  # an edge on an edge takes the cell beyond it too
    assert same.all(), f"{(~same).sum()} cells are neither"
    assert (grid == overlapped).mean() > 0.99 and (grid != 255).any()


def test_export_tif_over_the_cap_is_a_422_naming_a_resolution_that_fits(site):
    r = site.c.get(f"/api/flights/{site.flights['main']}/export.tif", params={"resolution_m": 0.0005})
    assert r.status_code == 422 and "ask for resolution_m of at least" in r.json()["detail"], r.text


def test_an_orthomosaic_without_a_finished_run_is_said_not_a_500(settings, tmp_path):
    with unrun_ortho(settings, tmp_path, "not run") as (c, flight, item):
        r = c.get(f"/api/flights/{flight}/report.json")
        assert r.status_code == 200, r.text
        o = _media_item(r.json(), item["id"])["orthomosaic"]
        assert o["run"] is None and o["no_run"].startswith("no finished run of this orthomosaic yet")
        assert o["crs"] == "EPSG:32633" and o["gsd_cm"] == pytest.approx(5.0)
        html = c.get(f"/api/flights/{flight}/report.html")
        assert html.status_code == 200 and "no finished run of this orthomosaic yet" in html.text
        r = c.get(f"/api/flights/{flight}/export.tif")
        assert r.status_code == 409 and "no photo or orthomosaic" in r.json()["detail"], r.text


def test_verify_hashes_the_orthomosaics_cogs_in_the_store_again(site):
    """``POST /api/reports/verify`` reads each COG the report names from the store: one changed bit of the risk
    COG, or the file gone, is a mismatch naming it (the signature still valid); put back, the report verifies."""
    s = site
    report = s.c.get(f"/api/flights/{s.flights['main']}/report.json").json()
    o = _media_item(report, s.items["main"]["id"])["orthomosaic"]
    pred_id, named = o["run"]["prediction_id"], o["provenance"]["cogs"]["risk"]["sha256"]

    def verify(body: dict) -> dict:
        r = s.c.post("/api/reports/verify", json=body, headers=bearer("regulator"))
        assert r.status_code == 200, r.text
        return r.json()

    ok = verify(report)
    assert ok["valid"] and not ok["hash_mismatches"], ok
    stripped = json.loads(json.dumps(report))
    _media_item(stripped, s.items["main"]["id"])["orthomosaic"]["provenance"]["cogs"] = {}
    assert verify(stripped)["hashes_checked"] == ok["hashes_checked"] - len(orthomosaics.LAYERS)
    path = _cog(s, "main", pred_id, "risk")
    data = path.read_bytes()
    what = f"orthomosaic {s.items['main']['id']} run {pred_id} risk COG: the report names {named[:16]}…, the store has"
    try:
        path.write_bytes(data[:-1] + bytes([data[-1] ^ 1]))
        bad = verify(report)
        changed = hashlib.sha256(path.read_bytes()).hexdigest()
        assert bad["signature_valid"] and not bad["valid"] and bad["hashes_checked"] == ok["hashes_checked"]
        assert bad["hash_mismatches"] == [f"{what} {changed[:16]}…"]
        path.unlink()
        assert verify(report)["hash_mismatches"] == [f"{what} nothing"]
    finally:
        path.write_bytes(data)
    assert verify(report)["valid"]
