"""A flight's UA figures (PATCH /api/flights/{id}) and the critical area the API and the flight page show."""

from __future__ import annotations

import subprocess

import pytest

from app.risk.critical_area import UaSpec, critical_area
from tests.web.conftest import bearer, connect

UA = {"ua_dimension_m": 1.2, "ua_speed_ms": 18.0, "ua_mass_kg": 4.5}


def test_ua_figures_give_the_critical_area_everywhere(client, settings):
    r = client.post("/api/flights", json={"name": "survey", "altitude_m": 60})
    assert r.status_code == 201 and r.json()["critical_area"] is None
    fid = r.json()["id"]
    page = client.get(f"/flights/{fid}", headers={"accept": "text/html"}).text
    assert 'id="critical-area-missing"' in page

    r = client.patch(f"/api/flights/{fid}", json=UA)
    assert r.status_code == 200, r.text
    body = r.json()
    expected = critical_area(UaSpec(1.2, 18.0, 4.5))["critical_area_m2"]
    assert body["critical_area"]["critical_area_m2"] == pytest.approx(expected)
    assert body["altitude_m"] == 60 and body["name"] == "survey"  # fields not given stay
    assert client.get(f"/api/flights/{fid}").json()["critical_area"]["inputs"]["speed_ms"] == 18.0
    page = client.get(f"/flights/{fid}", headers={"accept": "text/html"}).text
    assert f"{expected:.1f} m²" in page and "not a ground risk class" in page

    r = client.patch(f"/api/flights/{fid}", json={"ua_mass_kg": None})  # null clears one value
    assert r.status_code == 200 and r.json()["critical_area"] is None and r.json()["ua_speed_ms"] == 18.0
    with connect(settings) as conn:
        rows = conn.exec_driver_sql("SELECT actor, detail FROM audit_events WHERE action = 'flight.update' "
                                    "ORDER BY id").all()
    assert [a for a, _ in rows] == ["analyst", "analyst"] and "4.5" in str(rows[1][1])


@pytest.mark.parametrize("body, word", [({"ua_speed_ms": 900}, "ua_speed_ms"),
                                        ({"ua_dimension_m": 0}, "ua_dimension_m"),
                                        ({"name": None}, "name"), ({"colour": "red"}, "colour")])
def test_bad_updates_are_refused_with_a_message_and_change_nothing(client, body, word):
    fid = client.post("/api/flights", json={"name": "f", **UA}).json()["id"]
    r = client.patch(f"/api/flights/{fid}", json=body)
    assert r.status_code == 422 and word in r.text
    assert client.get(f"/api/flights/{fid}").json()["ua_speed_ms"] == 18.0


def test_only_analysts_change_a_flight(client, app_client):
    fid = client.post("/api/flights", json={"name": "f"}).json()["id"]
    for role in ("annotator", "regulator"):
        r = app_client.patch(f"/api/flights/{fid}", json=UA, headers=bearer(role))
        assert r.status_code == 403, role
    assert app_client.patch("/api/flights/999", json=UA, headers=bearer("admin")).status_code == 404


@pytest.mark.pdf
def test_the_report_carries_the_critical_area(client, tmp_path):
    fid = client.post("/api/flights", json={"name": "report", **UA}).json()["id"]
    expected = critical_area(UaSpec(1.2, 18.0, 4.5))
    report = client.get(f"/api/flights/{fid}/report.json").json()
    assert report["critical_area"]["critical_area_m2"] == pytest.approx(expected["critical_area_m2"])
    pdf = tmp_path / "r.pdf"
    pdf.write_bytes(client.get(f"/api/flights/{fid}/report.pdf").content)
    text = subprocess.run(["pdftotext", "-raw", str(pdf), "-"], capture_output=True, text=True, check=True).stdout
    assert "UA critical area (SORA 2.5 Annex F)" in text and f"{expected['critical_area_m2']:.1f} m²" in text
    assert "casex" in text
    bare = client.post("/api/flights", json={"name": "no UA"}).json()["id"]
    assert client.get(f"/api/flights/{bare}/report.json").json()["critical_area"] is None
    assert "Not computed" in client.get(f"/api/flights/{bare}/report.html").text
