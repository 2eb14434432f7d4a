"""The operational volume in the evidence report (issue 37): on a real server (uvicorn on loopback, real SQLite,
the tiny ONNX model) a flight of geotagged photos with a volume uploaded as KML; the report's JSON and HTML give
the share of the volume the analysed images cover, the expected people on the cells inside it only, the landing
zones inside it, and say what was not seen (the volume's uncovered part, a photo outside the model's domain,
a photo without a footprint), against figures worked by hand."""

from __future__ import annotations

import numpy as np
import pytest
from sqlalchemy import update

from app import models
from app.db import make_engine, make_session_factory
from app.geo.footprint import WGS84, transformer
from app.risk.density import PERSON_FOOTPRINT_M2
from app.risk.taxonomy import PERSON_CLASS_ID
from tests.geo.test_geo_volume import kml
from tests.web.conftest import grass_prediction, wait_job
from tests.web.test_geo_exports import geotagged_jpeg, plain_jpeg, stored_georef

W, H = 300, 200
PH, PW = 50, 80  # the stored probabilities' grid: the volume's edge falls between two columns of cells
MPP = 30.2 * 13.2 / (8.8 * W)  # the flight's height, sensor width and focal length: 15.1 cm/px
P_INSIDE, P_OUTSIDE = 10 / 255, 179 / 255  # P(person) on the left half (inside the volume), the right half;
# both exact in the stored uint8 form; the left half under the shipped rule's 0.05, so it holds landing zones


def _upload(http, flight: int, name: str, data: bytes) -> dict:
    (item,) = http.post(f"/api/flights/{flight}/media", files=[("files", (name, data, "image/jpeg"))]).json()
    assert wait_job(http.get, item["prediction"]["job"]["id"])["status"] == "done"
    return item


def _set_domain(settings, pred_id: int, inside: bool) -> None:
    """The stored domain check of a prediction (a real write): inside or outside the validated domain."""
    domain = {"in_domain": inside, "summary": "in domain" if inside else "too dark for the model (test)"}
    engine = make_engine(settings.database_url)
    try:
        with make_session_factory(engine)() as session:
            session.execute(update(models.Prediction).where(models.Prediction.id == pred_id).values(domain=domain))
            session.commit()
    finally:
        engine.dispose()


def _volume_ring(georef: dict) -> list[tuple[float, float]]:
    """The image's left half (in its own frame, turned by the yaw) and as much again beyond its left edge, as
    lon/lat: the image covers a third of it."""
    crs = georef["footprint_metric"]["crs"]
    tl, tr, br, bl = (np.array(p, float) for p in georef["footprint_metric"]["coordinates"][0][:4])
    across = tr - tl
    corners = [tl - across, (tl + tr) / 2, (bl + br) / 2, bl - across]
    lon, lat = transformer(crs, WGS84).transform([c[0] for c in corners], [c[1] for c in corners])
    ring = [(float(x), float(y)) for x, y in zip(lon, lat)]
    return ring + ring[:1]


def test_report_shows_the_volume_coverage_people_zones_and_what_was_not_seen(http, settings):
    flight = http.post("/api/flights", json={"name": "volume report", "altitude_m": 30.2, "sensor_width_mm": 13.2,
                                             "focal_length_mm": 8.8}).json()["id"]
    seen = _upload(http, flight, "seen.jpg", geotagged_jpeg())
    dark = _upload(http, flight, "dark.jpg", geotagged_jpeg(w=W + 2))  # the same ground, out of domain
    _upload(http, flight, "bare.jpg", plain_jpeg())  # no GPS: no footprint
    probs = np.zeros((24, PH, PW), np.float32)
    probs[3] = 1.0  # grass
    probs[PERSON_CLASS_ID, :, : PW // 2], probs[PERSON_CLASS_ID, :, PW // 2:] = P_INSIDE, P_OUTSIDE
    probs[3] -= probs[PERSON_CLASS_ID]
    grass_prediction(settings, seen["prediction"]["id"], probs, (H, W))
    _set_domain(settings, seen["prediction"]["id"], True)
    _set_domain(settings, dark["prediction"]["id"], False)
    ring = _volume_ring(stored_georef(settings, seen["id"]))
    r = http.put(f"/api/flights/{flight}/volume", files={"file": ("buffer.kml", kml(ring), "application/xml")})
    assert r.status_code == 200, r.text

    report = http.get(f"/api/flights/{flight}/report.json").json()
    sec = report["sora"]["volume"]
    v = sec["integrity"]
    assert v["filename"] == "buffer.kml" and v["uploaded_by"] == "analyst"
    assert v["area_m2"] == pytest.approx(1.5 * W * H * MPP ** 2, rel=0.005)
    assert v["covered_share"] == pytest.approx(1 / 3, rel=0.005)
    assert v["not_seen_m2"] == pytest.approx(W * H * MPP ** 2, rel=0.005)

    # people: only the cells inside the volume (the left half) count, and their area
    cell_m2 = W * H / (PH * PW) * MPP ** 2
    expected = P_INSIDE * (PH * PW // 2) * cell_m2 / PERSON_FOOTPRINT_M2
    rows = {row["filename"]: row for row in v["images"]}
    assert rows["seen.jpg"]["inside_share"] == pytest.approx(0.5)
    assert rows["seen.jpg"]["people"] == pytest.approx(expected, abs=0.01)
    assert rows["seen.jpg"]["area_km2"] == pytest.approx(W * H * MPP ** 2 / 2 / 1e6, rel=1e-6)
    whole = next(m for m in report["media"] if m["filename"] == "seen.jpg")["people"]["people"]
    assert whole > 5 * expected  # the whole image's count is not the volume's
    assert v["people"]["people"] == pytest.approx(expected, abs=0.01) and v["people"]["images"] == 1
    assert v["people"]["density_per_km2"] == pytest.approx(expected / (W * H * MPP ** 2 / 2 / 1e6), rel=1e-3)
    assert v["people"]["expected_on_covered"] == pytest.approx(expected, rel=0.01)
    assert rows["dark.jpg"]["people"] is None and "not assessable here" in rows["dark.jpg"]["excluded"]
    assert "bare.jpg" not in rows

    # landing zones: exactly the report's zones of the photo whose centre lies in its left half
    zones = next(m for m in report["media"] if m["filename"] == "seen.jpg")["landing_zones"]
    left = sorted(rank for rank, z in enumerate(zones, 1) if z["x"] + 0.5 < W / 2)
    assert left, "the test needs a zone inside the volume"
    assert sorted(z["rank"] for z in v["landing_zones"] if z["filename"] == "seen.jpg") == left
    assert rows["seen.jpg"]["zones_inside"] == len(left)

    said = " | ".join(v["not_seen"])
    assert "(66.7 %) of the volume lies in no analysed image" in said
    assert "dark.jpg: inside the volume, but people are not counted: outside the model's validated domain" in said
    assert "bare.jpg: no footprint" in said
    assert sorted(d["filename"] for d in sec["assurance"]["data"]) == ["dark.jpg", "seen.jpg"]

    html = http.get(f"/api/flights/{flight}/report.html").text
    assert 'id="sora-volume"' in html and "The analysed images cover 33.3% of it" in html
    assert f"{expected:.1f} (" in html and "not assessable here" in html and "bare.jpg: no footprint" in html

    # without a volume the section is absent
    assert http.delete(f"/api/flights/{flight}/volume").status_code == 200
    assert http.get(f"/api/flights/{flight}/report.json").json()["sora"]["volume"] is None
    assert 'id="sora-volume"' not in http.get(f"/api/flights/{flight}/report.html").text
