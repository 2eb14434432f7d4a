"""The regulator's flight page: the report's SORA sections, critical area, validated limits, open corrections
and reviews, from the same data as the signed report; read-only, linked from /regulator."""

from __future__ import annotations

import cv2
import numpy as np

from app.risk.render import encode_png
from tests.web.conftest import bearer, encode, synthetic_rgb
from tests.web.test_api import wait_job


def test_flight_evidence_page(app_client):
    c, analyst = app_client, bearer("analyst")
    fid = c.post("/api/flights", json={"name": "evidence", "altitude_m": 40, "ua_dimension_m": 1.0,
                                       "ua_speed_ms": 20.0, "ua_mass_kg": 3.0}, headers=analyst).json()["id"]
    r = c.post(f"/api/flights/{fid}/media", files=[("files", ("a.jpg", encode(synthetic_rgb()), "image/jpeg"))],
               headers=analyst)
    (item,) = r.json()
    assert wait_job(lambda p: c.get(p, headers=analyst), item["prediction"]["job"]["id"])["status"] == "done"
    ids = cv2.imdecode(np.frombuffer(c.get(f"/api/media/{item['id']}/data/classes.png", headers=analyst).content,
                                     np.uint8), cv2.IMREAD_UNCHANGED).copy()
    ids[0:10, 0:10] = 15  # a correction changes a pixel at least (issue 38)
    pred = c.get(f"/api/media/{item['id']}", headers=analyst).json()["prediction"]["id"]
    r = c.post(f"/api/media/{item['id']}/labels", data={"parent": f"prediction:{pred}"},
               files={"mask": ("m.png", encode_png(ids), "image/png")}, headers=bearer("annotator"))
    assert r.status_code == 201, r.text
    c.post(f"/api/labels/{r.json()['id']}/submit", headers=bearer("annotator"))

    listing = c.get("/regulator", headers={"accept": "text/html"} | bearer("regulator")).text
    assert f'href="/regulator/flights/{fid}"' in listing
    page = c.get(f"/regulator/flights/{fid}", headers={"accept": "text/html"} | bearer("regulator"))
    assert page.status_code == 200
    html = page.text
    for part in ("M1(A) Sheltering", "M1(B)/M1(C)", "Emergency landing", "UA critical area",
                 "Validated limits of the model", 'id="open-work"', "a.jpg", "submitted",
                 f"/api/flights/{fid}/report.pdf"):
        assert part in html, part
    assert "data:image/jpeg" not in html  # the page shows the figures, not the overlays (none are encoded)
    report = c.get(f"/api/flights/{fid}/report.json", headers=bearer("regulator")).json()
    assert report["media"][0]["overlay"].startswith("data:image/jpeg")  # the report keeps them
    assert f"{report['critical_area']['critical_area_m2']:.1f} m²" in html
    assert c.get(f"/regulator/flights/{fid}", headers=bearer("annotator")).status_code == 403
    assert c.get("/regulator/flights/999", headers=bearer("regulator")).status_code == 404
