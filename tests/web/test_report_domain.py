"""The evidence report carries an out-of-domain caveat in every section built on such media (issue 38): the
three SORA sections, the media's own image section and the people density; none where every media is inside.
Real SQLite file, real tiny model, real report rendering."""

from __future__ import annotations

import re

import numpy as np

from tests.web.conftest import encode, synthetic_rgb, wait_job
from tests.web.test_reprocess_browser import OUTSIDE, set_domain


def _upload(client, flight: int, name: str, rgb) -> dict:
    (item,) = client.post(f"/api/flights/{flight}/media", files=[("files", (name, encode(rgb), "image/jpeg"))]).json()
    assert wait_job(client.get, item["prediction"]["job"]["id"])["status"] == "done"
    return item


def _between(html: str, start: str, end: str) -> str:
    return html[html.index(start):html.index(end, html.index(start))]


def test_every_section_on_out_of_domain_media_carries_the_caveat(client, settings):
    flight = client.post("/api/flights", json={"name": "domain report", "altitude_m": 30}).json()["id"]
    inside = _upload(client, flight, "near.jpg", synthetic_rgb())
    far = _upload(client, flight, "far.jpg", np.roll(synthetic_rgb(), 50, axis=1))
    html = client.get(f"/api/flights/{flight}/report.html").text
    assert "domain-caveat" not in html  # nothing outside yet

    set_domain(settings, [far["prediction"]["id"]], OUTSIDE)
    html = client.get(f"/api/flights/{flight}/report.html").text
    caveat = re.compile(r'class="warn domain-caveat">Caveat: built on media outside the model\'s validated domain:\s*'
                        rf'far\.jpg \(media {far["id"]}: outside the validated domain: ground scale 14 cm/px')
    for start, end in (('id="sora-m1a"', 'id="sora-m1bc"'), ('id="sora-m1bc"', 'id="sora-landing"'),
                       ('id="sora-landing"', 'id="critical-area"'), (f'id="media-{far["id"]}"', 'id="reviews"'),
                       ('id="people-density"', "</section>")):
        assert caveat.search(_between(html, start, end)), start
    assert "domain-caveat" not in _between(html, f'id="media-{inside["id"]}"', f'id="media-{far["id"]}"')
    assert "near.jpg (media" not in html.split("domain-caveat", 1)[1].split("</p>", 1)[0]

    only_inside = client.get(f"/api/flights/{flight}/report.html?media={inside['id']}").text
    assert "domain-caveat" not in only_inside
    page = client.get(f"/regulator/flights/{flight}", headers={"accept": "text/html"}).text
    assert caveat.search(page)
