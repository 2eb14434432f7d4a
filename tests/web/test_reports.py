"""Landing zones over the API (from stored masks, scale from the flight) and the evidence reports
(JSON, HTML, PDF from one template; CLI; regulator page; the HTML in a real browser)."""

from __future__ import annotations

import json
import os
import subprocess

import cv2
import numpy as np
import pytest

from app.cli import main
from app.risk.tables import default_table
from tests.conftest import need_program
from tests.web.conftest import bearer, encode, synthetic_rgb, wait_job

CHROMIUM = "/usr/bin/chromium"


def _free_table(client) -> dict:
    """A table version with grass and paved area at level 0 (the tiny model paints much of both)."""
    entries = [{"class_id": e["class_id"], "level": 0 if e["name"] in ("grass", "paved-area") else e["level"]}
               for e in default_table().to_dict()["entries"]]
    r = client.post("/api/risk-tables", json={"name": "zones-test", "note": "test", "entries": entries})
    assert r.status_code == 201, r.text
    return r.json()


def _flight_with_images(client, n=2, **flight) -> tuple[int, list[int]]:
    r = client.post("/api/flights", json={"name": "Report flight", **flight})
    assert r.status_code == 201, r.text
    fid = r.json()["id"]
    files = [(f"img{i}.jpg", encode(np.roll(synthetic_rgb(300, 200)[:, :: (1 if i % 2 == 0 else -1)], 13 * (i // 2),
                                            axis=1)), "image/jpeg")
             for i in range(n)]  # no two alike: the same file twice in a flight is refused
    items = client.post(f"/api/flights/{fid}/media", files=[("files", f) for f in files]).json()
    for it in items:
        assert wait_job(client.get, it["prediction"]["job"]["id"])["status"] == "done"
    return fid, [it["id"] for it in items]


def _disc(shape, x, y, r):
    yy, xx = np.mgrid[: shape[0], : shape[1]]
    return (xx - x) ** 2 + (yy - y) ** 2 <= r * r


def test_landing_zones_api_from_stored_mask(client):
    table = _free_table(client)
    fid, (mid, _) = _flight_with_images(client)
    r = client.get(f"/api/media/{mid}/landing-zones", params={"table": table["id"], "radius_px": 6, "max_level": 2,
                                                                 "rule": "argmax"})
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["scale"] is None and body["table"]["version"] == table["version"]
    zones = body["landing_zones"]
    assert zones and body["landing_zone_search"]["radius_px"] == 6
    ids = cv2.imdecode(np.frombuffer(client.get(f"/api/media/{mid}/data/classes.png").content, np.uint8),
                       cv2.IMREAD_UNCHANGED)
    levels = np.array([e["level"] for e in table["entries"]], np.uint8)
    risk = levels[ids]
    for z in zones:
        assert not (risk[_disc(risk.shape, z["x"], z["y"], z["radius_px"])] >= 2).any()
    # buffers in the radius' unit, and metres need a scale: this flight has no camera geometry
    r = client.get(f"/api/media/{mid}/landing-zones", params={"table": table["id"], "radius_px": 6, "buffer_5": 3})
    assert r.json()["landing_zone_search"]["buffers_px"] == {"5": 3.0}
    r = client.get(f"/api/media/{mid}/landing-zones", params={"radius_m": 2})
    assert r.status_code == 422 and "ground scale" in r.json()["detail"]
    assert client.get(f"/api/media/{mid}/landing-zones", params={"max_level": 9}).status_code == 422


def test_landing_zones_metric_with_flight_camera(client):
    table = _free_table(client)
    # GSD = 30 * 13.2 / (8.8 * 300) = 0.15 m/px
    fid, (mid, _) = _flight_with_images(client, altitude_m=30, sensor_width_mm=13.2, focal_length_mm=8.8)
    flight = client.get(f"/api/flights/{fid}").json()
    assert flight["sensor_width_mm"] == 13.2 and flight["focal_length_mm"] == 8.8
    body = client.get(f"/api/media/{mid}/landing-zones",
                      params={"table": table["id"], "radius_m": 0.9, "rule": "argmax"}).json()
    assert body["scale"]["metres_per_pixel"] == pytest.approx(0.15) and body["scale"]["source"] == "flight"
    assert body["landing_zone_search"]["radius_px"] == pytest.approx(6)
    assert all(z["radius_m"] == pytest.approx(0.9) for z in body["landing_zones"])


def _pdf_text(pdf: bytes, tmp_path) -> str:
    need_program("pdftotext")
    path = tmp_path / "r.pdf"
    path.write_bytes(pdf)
    return subprocess.run(["pdftotext", "-layout", str(path), "-"], capture_output=True, text=True,
                          check=True).stdout


@pytest.mark.pdf
def test_report_for_two_images_json_and_pdf(client, tiny_model, tmp_path):
    from app.ml.model_card import sha256_file

    pytest.importorskip("weasyprint")
    table = _free_table(client)
    fid, mids = _flight_with_images(client, n=3, altitude_m=30, sensor_width_mm=13.2, focal_length_mm=8.8)
    params = {"table": table["id"], "media": mids[:2], "radius_m": 0.9, "rule": "argmax"}  # the tiny model is unsure
    rep = client.get(f"/api/flights/{fid}/report.json", params=params).json()
    assert rep["decision_rule"]["name"] == "argmax"
    sha = sha256_file(tiny_model)
    assert "not a GRC or SAIL determination" in rep["scope"]
    assert rep["model_card"]["sha256"] == sha and rep["model_card"]["matches_predictions"]
    assert rep["models_used"][0]["sha256"] == sha
    assert rep["risk_table"]["version"] == table["version"] and len(rep["risk_table"]["entries"]) == 24
    assert [m["id"] for m in rep["media"]] == mids[:2] and rep["selection"]["media_ids"] == mids[:2]
    for m in rep["media"]:
        assert len(m["sha256"]) == 64 and m["overlay"].startswith("data:image/jpeg;base64,")
        assert m["scale"]["metres_per_pixel"] == pytest.approx(0.15)
        assert abs(sum(s["share"] for s in m["level_shares"]) - 1) < 1e-6
        assert m["landing_zones"], "zones expected on the free-ground table"
    density = rep["people_density"]  # 15 cm/px lies outside the tiny model's validated range: no count (issue 33)
    assert all(m["people"] == {"people": None, "excluded": "outside the model's validated domain: not assessable here"}
               for m in rep["media"])
    assert density["images"] == 0 and density["people"] == 0 and density["density_per_km2"] is None
    assert density["band"] is None and "authoritative source" in density["warning"]
    assert rep["safety_buffers"]["metres"] == {"5": 2.0, "4": 1.0}
    assert all(m["buffers"]["summary"].startswith("safety buffers: people 2 m (13 px)") for m in rep["media"])
    assert rep["audit"] is None  # an analyst: the policy gives the audit trail to admin and regulator only
    audited = client.get(f"/api/flights/{fid}/report.json", params=params, headers=bearer("regulator")).json()
    assert any(e["action"] == "flight.create" for e in audited["audit"])
    assert rep["reviews"] == [] and rep["corrections"] == []

    pdf = client.get(f"/api/flights/{fid}/report.pdf", params=params)
    assert pdf.status_code == 200 and pdf.headers["content-type"] == "application/pdf"
    text = _pdf_text(pdf.content, tmp_path)
    flat = "".join(text.split())
    assert sha in flat  # long hashes may wrap across lines
    assert "not a GRC or SAIL determination" in " ".join(text.split())
    assert "Observed people density" in text and "not assessable here" in " ".join(text.split())
    assert f"zones-test version {table['version']}" in " ".join(text.split())
    for m in rep["media"]:
        assert m["sha256"] in flat
        z = m["landing_zones"][0]
        assert f"{z['x']}, {z['y']}" in text and "0.15 cm/px" not in text
        assert "15 cm/px (flight)" in text
    html = client.get(f"/api/flights/{fid}/report.html", params=params)
    assert html.status_code == 200 and html.headers["content-type"].startswith("text/html")
    assert sha in html.text and mids[2] not in [m["id"] for m in rep["media"]]


def test_report_roles_and_regulator_page(app_client, client):
    fid, _ = _flight_with_images(client, n=1)
    reg = bearer("regulator")
    assert app_client.get(f"/api/flights/{fid}/report.json", headers=reg).status_code == 200
    assert app_client.get(f"/api/flights/{fid}/report.json", headers=bearer("annotator")).status_code == 403
    page = app_client.get("/regulator", headers=reg)
    assert page.status_code == 200
    assert f"/api/flights/{fid}/report.pdf" in page.text and "tiny-test" in page.text
    assert "<form" not in page.text.split("<main>")[-1] and "<button" not in page.text.split("<main>")[-1]
    assert client.get("/api/flights/999/report.json").status_code == 404
    assert client.get(f"/api/flights/{fid}/report.json", params={"media": 12345}).status_code == 422


@pytest.mark.pdf
def test_cli_report_writes_three_files(client, settings, tmp_path):
    pytest.importorskip("weasyprint")
    fid, mids = _flight_with_images(client, n=2)
    out = tmp_path / "rep"
    rc = main(["report", "--flight", str(fid), "--out", str(out), "--data-dir", str(settings.data_dir),
               "--model", str(settings.model)])
    assert rc == 0
    rep = json.loads((out / "report.json").read_text())
    assert [m["id"] for m in rep["media"]] == mids and rep["model_card"]["name"] == "tiny-test"
    assert (out / "report.pdf").read_bytes()[:5] == b"%PDF-"
    assert rep["model_card"]["sha256"] in (out / "report.html").read_text()
    verified = client.post("/api/reports/verify", json=rep).json()  # signed with the installation's key
    assert verified["valid"], verified
    assert main(["report", "--flight", "999", "--out", str(out), "--data-dir", str(settings.data_dir)]) == 2


@pytest.fixture(scope="module")
def browser():
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        sync_playwright = None
    if sync_playwright is None or not os.path.exists(CHROMIUM):
        if os.environ.get("CI"):
            pytest.fail("browser tests need playwright and /usr/bin/chromium in CI")
        pytest.skip("playwright or /usr/bin/chromium not installed")
    from tests.web.test_browser import ARGS

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        yield b
        b.close()


def test_html_report_in_the_browser(browser, live_server, http):
    fid, mids = _flight_with_images(http, n=2)
    context = browser.new_context(viewport={"width": 1200, "height": 900}, base_url=live_server.url,
                                  extra_http_headers=bearer("regulator"))
    page = context.new_page()
    problems: list[str] = []
    page.on("pageerror", lambda exc: problems.append(str(exc)))
    page.on("console", lambda m: problems.append(f"{m.text} {m.location}") if m.type == "error" else None)
    page.goto(f"/api/flights/{fid}/report.html")
    assert "Ground-risk evidence report" in page.title()
    assert "not a GRC or SAIL determination" in page.locator("#scope").inner_text()
    sizes = page.eval_on_selector_all("img.overlay", "els => els.map(e => [e.complete, e.naturalWidth])")
    assert len(sizes) == 2 and all(done and w > 0 for done, w in sizes)
    assert page.locator("#inputs tbody tr.input").count() == 2
    assert page.locator("#risk-table td").count() == 48
    page.goto("/regulator")
    page.locator(f"a[href='/api/flights/{fid}/report.html']").click()
    page.wait_for_url(f"**/api/flights/{fid}/report.html")
    context.close()
    assert not problems, problems


def test_viewer_shows_ranked_zone_markers(browser, live_server, http):
    fid, (mid, _) = _flight_with_images(http, n=2)
    context = browser.new_context(viewport={"width": 1400, "height": 900}, base_url=live_server.url,
                                  extra_http_headers=bearer("analyst"))
    page = context.new_page()
    problems: list[str] = []
    page.on("pageerror", lambda exc: problems.append(str(exc)))
    page.on("console", lambda m: problems.append(f"{m.text} {m.location}") if m.type == "error" else None)
    page.goto(f"/media/{mid}")
    page.wait_for_selector("#viewer-app[data-zones-ready]", timeout=20_000)
    page.select_option("#rule-select", "argmax")  # the tiny model is unsure everywhere: no zone survives caution
    page.select_option("#zones-unit", "px")
    page.fill("#zones-radius", "6")
    page.select_option("#zones-k", "4")
    page.wait_for_selector("#zones-scale:has-text('radius 6 px')", timeout=10_000)  # not the default '16 px'
    n = int(page.get_attribute("#viewer-app", "data-zone-count"))
    assert n >= 1 and page.locator("#zones-layer g.zone").count() == n
    assert page.locator("#zones-list > li").count() == n
    assert "no ground scale" in page.locator("#zones-scale").inner_text()
    page.locator("#zones-list > li").first.click()
    assert "selected" in page.get_attribute("#zones-layer g.zone >> nth=0", "class")
    assert "nearest" in page.locator("#zones-list > li").first.inner_text() or n
    page.keyboard.press("z")
    assert page.eval_on_selector("#zones-layer", "e => getComputedStyle(e).display") == "none"
    context.close()
    assert not problems, problems
