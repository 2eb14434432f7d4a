"""The server runs each image at the scale its flight's altitude and camera call for, stores the plan and
shows it in the viewer (a warning when the scale is unknown)."""

from __future__ import annotations

import pytest

from tests.web.conftest import encode, synthetic_rgb, wait_job
from tests.web.test_browser import browser, page  # noqa: F401  (fixtures)


def _upload(client, **flight) -> dict:
    fid = client.post("/api/flights", json={"name": "Scale flight", **flight}).json()["id"]
    item = client.post(f"/api/flights/{fid}/media",
                       files=[("files", ("a.jpg", encode(synthetic_rgb(450, 300)), "image/jpeg"))]).json()[0]
    assert wait_job(client.get, item["prediction"]["job"]["id"])["status"] == "done"
    return client.get(f"/api/media/{item['id']}").json()


def test_prediction_stores_the_scale_plan(client):
    # 6 m above ground, 13.2 mm sensor, 8.8 mm lens, 450 px wide: 2.0 cm/px; the tiny model's reference is
    # 2 cm/px, so the image runs at native scale, tiled into 256x192 tiles
    known = _upload(client, altitude_m=6, sensor_width_mm=13.2, focal_length_mm=8.8)["prediction"]["scale"]
    assert known["status"] == "known" and known["gsd_cm"] == pytest.approx(2.0)
    assert known["working_scale"] == pytest.approx(1.0) and known["tiles"] > 1 and known["in_validated_range"]
    assert known["gsd_source"] == "flight"
    unknown = _upload(client)["prediction"]["scale"]
    assert unknown["status"] == "unknown" and unknown["tiles"] == 1 and "no ground scale" in unknown["note"]
    far = _upload(client, altitude_m=60, sensor_width_mm=13.2, focal_length_mm=8.8)["prediction"]["scale"]
    assert far["in_validated_range"] is False and far["capped"]


def test_viewer_says_which_scale_was_used(page, client):  # noqa: F811
    known = _upload(client, altitude_m=6, sensor_width_mm=13.2, focal_length_mm=8.8)
    page.goto(f"/media/{known['id']}")
    page.wait_for_selector("#scale-info")
    text = page.inner_text("#scale-info")
    assert "GSD 2 cm/px (flight)" in text and "tiles" in text
    unknown = _upload(client)
    page.goto(f"/media/{unknown['id']}")
    page.wait_for_selector("#scale-info.warn")
    assert "scale: unknown" in page.inner_text("#scale-info")


def test_report_states_each_inputs_scale_and_the_models_range(client):
    media = _upload(client, altitude_m=60, sensor_width_mm=13.2, focal_length_mm=8.8)
    fid = media["flight_id"]
    report = client.get(f"/api/flights/{fid}/report.json").json()
    scale = report["media"][0]["prediction"]["scale"]
    assert scale["warning"] and "outside the validated" in scale["summary"]
    assert report["model_card"]["gsd"]["validated_cm_per_px"] == [0.5, 8.0]
    html = client.get(f"/api/flights/{fid}/report.html").text
    assert "outside the validated 0.5-8 cm/px" in html and 'id="model-gsd"' in html


def test_domain_check_stored_filtered_and_shown(page, client):  # noqa: F811
    far = _upload(client, altitude_m=60, sensor_width_mm=13.2, focal_length_mm=8.8)
    check = far["prediction"]["domain"]
    assert check["in_domain"] is False and "outside the validated range" in check["summary"]
    fid = far["flight_id"]
    outside = client.get(f"/api/flights/{fid}/media", params={"domain": "outside"}).json()
    assert [m["id"] for m in outside] == [far["id"]]
    assert client.get(f"/api/flights/{fid}/media", params={"domain": "inside"}).json() == []
    assert client.get(f"/api/flights/{fid}/media", params={"domain": "bogus"}).status_code == 422
    page.goto(f"/flights/{fid}")
    page.wait_for_selector(".badge.domain-outside")
    page.select_option("#domain-filter", "inside")
    page.wait_for_selector("#gallery figure", state="detached")
    page.goto(f"/media/{far['id']}")
    page.wait_for_selector("#domain-info.warn")
    assert "outside the validated domain" in page.inner_text("#domain-info")
    html = client.get(f"/api/flights/{fid}/report.html").text
    assert "outside the validated domain: GSD" in html


def test_a_server_on_the_shipped_model_offers_every_shipped_version(settings):
    from dataclasses import replace

    from fastapi.testclient import TestClient

    from app.main import create_app
    from app.ml.shipped import resolve_model, shipped_models
    from tests.web.conftest import login

    with TestClient(create_app(replace(settings, model=resolve_model()))) as c:
        versions = login(c, "analyst").get("/api/models").json()
    from app.ml.model_card import load_card

    shas = {v["sha256"] for v in versions}
    assert shas >= {load_card(p, verify=False).sha256 for p in shipped_models()}, versions
    assert [v["sha256"] for v in versions if v["is_active"]] == [load_card(resolve_model(), verify=False).sha256]


def test_report_states_the_validated_limits_of_the_shipped_model(settings):
    from dataclasses import replace

    from fastapi.testclient import TestClient

    from app.main import create_app
    from app.ml.model_card import load_card
    from app.ml.shipped import resolve_model
    from app.risk.taxonomy import CLASS_NAMES
    from tests.web.conftest import login

    card = load_card(resolve_model())
    cm = card.extra["metrics"]["classes"]["confusion"]
    person = CLASS_NAMES.index("person")
    with TestClient(create_app(replace(settings, model=resolve_model()))) as c:
        client = login(c, "analyst")
        fid = client.post("/api/flights", json={"name": "limits"}).json()["id"]
        limits = client.get(f"/api/flights/{fid}/report.json").json()["model_card"]["metrics"]["validated_limits"]
        html = client.get(f"/api/flights/{fid}/report.html").text
    rows = {r["name"]: r for r in limits}
    assert set(rows) == {"person", "dog", "car", "bicycle"}
    assert rows["person"]["recall"] == pytest.approx(cm[person][person] / sum(cm[person]))
    assert 0.5 < rows["person"]["recall"] <= 1 and rows["person"]["pixels"] == sum(cm[person])
    assert 'id="validated-limits"' in html and "Recall (true pixels found)" in html


def test_the_zone_search_says_which_limit_left_no_zone(page, client):  # noqa: F811
    media = _upload(client, altitude_m=30, sensor_width_mm=13.2, focal_length_mm=8.8)  # 10 cm/px: 45 m wide
    search = client.get(f"/api/media/{media['id']}/landing-zones", params={"radius_m": 500}).json()
    assert search["landing_zones"] == []
    assert "does not fit inside the image (450 x 300 px)" in search["landing_zone_search"]["no_zone_reason"]
    page.goto(f"/media/{media['id']}")
    page.wait_for_selector("#viewer-app[data-ready=true]")
    page.keyboard.press("z")
    page.fill("#zones-radius", "500")
    page.wait_for_function("() => (document.getElementById('zones-empty')?.textContent || '')"
                           ".startsWith('No zone fits: the radius')")
    assert "does not fit inside the image" in page.inner_text("#zones-empty")


def test_a_server_with_test_time_views_records_them(settings):
    from dataclasses import replace

    from fastapi.testclient import TestClient

    from app.main import create_app
    from tests.web.conftest import login

    with TestClient(create_app(replace(settings, views="flips"))) as c:
        scale = _upload(login(c, "analyst"))["prediction"]["scale"]
    assert scale["views"] == "flips" and "x 4 views (flips)" in scale["summary"]


def test_report_says_on_which_cpu_kinds_the_model_was_measured(tmp_path, template_db):
    from fastapi.testclient import TestClient

    from app.main import create_app
    from app.ml.cpu import cpu_info
    from app.ml.model_card import record_cpu_figures
    from tests.conftest import make_tiny_model
    from tests.web.conftest import login, make_settings

    model = make_tiny_model(tmp_path / "own.onnx")
    figures = {"cpu": {"model": "Some CPU"}, "images": 40, "class_miou": 0.61, "risk_miou": 0.79,
               "person_iou": 0.64, "high_risk_called_safe": 0.037}
    record_cpu_figures(model, "elsewhere", figures)
    here = cpu_info()["int8_path"]
    for measured_here in (False, True):
        if measured_here:
            record_cpu_figures(model, here, {**figures, "cpu": {"model": "This CPU"}})
        settings = make_settings(tmp_path / f"data{measured_here}", template_db, model)
        with TestClient(create_app(settings)) as app_client:
            client = login(app_client, "analyst")
            fid = _upload(client)["flight_id"]
            section = client.get(f"/api/flights/{fid}/report.json").json()["model_card"]["by_cpu"]
            html = client.get(f"/api/flights/{fid}/report.html").text
        assert section["here"] == here and section["here_measured"] is measured_here
        assert [e["int8_path"] for e in section["measured"]] == sorted(["elsewhere"] + [here] * measured_here)
        assert 'id="model-by-cpu"' in html and "int8 path elsewhere (Some CPU, 40 val images): class mIoU 0.61" in html
        assert ("is not among them" in html) is not measured_here
