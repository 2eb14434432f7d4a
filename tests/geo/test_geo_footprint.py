"""Georeferencing core (app/geo): nadir footprint corners against hand computation, geotags written by Pillow
(GPS EXIF, a DJI XMP packet), broken and missing tags staying unknown and said."""

from __future__ import annotations

import io
import math

import numpy as np
import pytest
from PIL import Image

from app.geo.cameras import sensor_width
from app.geo.footprint import georeference, nadir_corners, utm_crs
from app.geo.metadata import GeoTags, read_geotags

# 100 m above ground, 10 mm lens, 10 mm sensor, 1000 x 500 px: GSD 0.1 m/px, ground 100 m x 50 m
GSD, W, H = 100 * 10 / (10 * 1000), 1000, 500


@pytest.mark.parametrize("yaw, expected", [
    # (east, north) of top-left, top-right, bottom-right, bottom-left, worked by hand
    (0, [(-50, 25), (50, 25), (50, -25), (-50, -25)]),
    (90, [(25, 50), (25, -50), (-25, -50), (-25, 50)]),  # the top to the east, the image's left to the north
    # cos 37 = 0.79864, sin 37 = 0.60182: TL east -50 cos + 25 sin, north 50 sin + 25 cos, ...
    (37, [(-24.8865, 50.0570), (54.9775, -10.1250), (24.8865, -50.0570), (-54.9775, 10.1250)]),
])
def test_nadir_corners_by_hand(yaw, expected):
    assert GSD == pytest.approx(0.1)
    np.testing.assert_allclose(nadir_corners(GSD, W, H, yaw), expected, atol=2e-3)


def test_utm_zone():
    assert utm_crs(9.0, 0.0) == "EPSG:32632"
    assert utm_crs(13.4, 52.5) == "EPSG:32633"
    assert utm_crs(-70.6, -33.4) == "EPSG:32719"
    assert utm_crs(180.0, 10.0) == "EPSG:32660"


def tags(**values) -> GeoTags:
    return GeoTags(values=values, sources={k: f"test {k}" for k in values})


def test_footprint_on_the_ground_yaw_90():
    # on zone 32's central meridian at the equator: a metre is 1 / 110 574 deg of latitude, 1 / 111 320 of
    # longitude (UTM's 0.9996 scale there moves these by 0.04 %, well inside the tolerance)
    geo = georeference(tags(latitude=0.0, longitude=9.0, relative_altitude_m=100.0, focal_length_mm=10.0,
                            gimbal_yaw_deg=90.0, gimbal_pitch_deg=-90.0), {"sensor_width_mm": 10.0}, W, H)
    assert geo["status"] == "known" and geo["nadir"] is True and geo["gsd_cm"] == pytest.approx(10.0)
    ring = np.array(geo["footprint"]["coordinates"][0])
    assert ring.shape == (5, 2) and (ring[0] == ring[-1]).all()
    expected = np.array([(25, 50), (25, -50), (-25, -50), (-25, 50)]) / [111_320, 110_574] + [9.0, 0.0]
    np.testing.assert_allclose(ring[:4], expected, atol=2e-7)
    metric = np.array(geo["footprint_metric"]["coordinates"][0][:4])
    assert geo["footprint_metric"]["crs"] == "EPSG:32632"
    np.testing.assert_allclose(metric - metric.mean(axis=0), [(25, 50), (25, -50), (-25, -50), (-25, 50)], atol=1e-3)
    assert geo["sources"]["sensor_width_mm"] == "flight sensor width"
    assert geo["sources"]["altitude_agl_m"] == "test relative_altitude_m (above take-off)"


def test_flight_fields_override_tags_and_camera_table():
    geo = georeference(tags(latitude=52.5, longitude=13.4, relative_altitude_m=30.0, focal_length_mm=8.8,
                            model="FC6310", gimbal_pitch_deg=-89.9, gimbal_yaw_deg=10.0), {}, 5472, 3648)
    assert geo["values"]["sensor_width_mm"] == 13.2
    assert geo["sources"]["sensor_width_mm"].startswith("camera table (DJI Phantom 4 Pro")
    assert geo["gsd_cm"] == pytest.approx(30 * 13.2 / (8.8 * 5472) * 100, rel=1e-3)
    over = georeference(GeoTags(geo["tags"]["values"], geo["tags"]["sources"]), {"altitude_agl_m": 60.0}, 5472, 3648)
    assert over["gsd_cm"] == pytest.approx(2 * geo["gsd_cm"], rel=1e-3)
    assert over["sources"]["altitude_agl_m"] == "flight altitude (height above ground)"


def test_not_nadir_gives_no_footprint_and_says_so():
    geo = georeference(tags(latitude=1.0, longitude=2.0, relative_altitude_m=50.0, focal_length_mm=10.0,
                            gimbal_pitch_deg=-45.0), {"sensor_width_mm": 10.0}, W, H)
    assert geo["nadir"] is False and geo["footprint"] is None and geo["gsd_cm"] is not None
    assert geo["status"] == "partial"
    assert any("not a nadir photo" in n for n in geo["notes"])


def test_missing_everything_is_unknown_and_said():
    geo = georeference(GeoTags(), {}, W, H)
    assert geo["status"] == "unknown" and geo["footprint"] is None and geo["gsd_cm"] is None
    assert set(geo["unknown"]) == {"latitude", "longitude", "altitude_agl_m", "focal_length_mm", "sensor_width_mm",
                                   "yaw_deg", "pitch_deg"}
    assert any("pitch unknown" in n for n in geo["notes"])


def test_yaw_unknown_is_said():
    geo = georeference(tags(latitude=1.0, longitude=2.0), {"altitude_agl_m": 50.0, "focal_length_mm": 10.0,
                                                            "sensor_width_mm": 10.0}, W, H)
    assert geo["footprint"] is not None and "yaw_deg" in geo["unknown"]
    assert any("yaw unknown" in n for n in geo["notes"])


def test_camera_table():
    assert sensor_width("fc 6310") == (13.2, 'DJI Phantom 4 Pro / Pro V2.0 (1")')
    assert sensor_width("no such camera") is None and sensor_width(None) is None


DJI_XMP = (b'<?xpacket begin="" id="W5M0MpCehiHzreSzNTczkc9d"?><x:xmpmeta xmlns:x="adobe:ns:meta/">'
           b'<rdf:RDF xmlns:rdf="http://www.w3.org/1999/02/22-rdf-syntax-ns#"><rdf:Description rdf:about="" '
           b'xmlns:drone-dji="http://www.dji.com/drone-dji/1.0/" drone-dji:RelativeAltitude="+30.20" '
           b'drone-dji:GimbalYawDegree="-37.50" drone-dji:FlightYawDegree="-36.9">'
           b'<drone-dji:GimbalPitchDegree>-89.90</drone-dji:GimbalPitchDegree>'
           b'</rdf:Description></rdf:RDF></x:xmpmeta><?xpacket end="w"?>')


def photo(gps: dict | None = None, xmp: bytes | None = None, model: str | None = "FC6310",
          focal=8.8) -> bytes:
    exif = Image.Exif()
    if model:
        exif[0x010F], exif[0x0110] = "DJI", model
    if focal is not None:
        exif[0x8769] = {0x920A: focal}
    if gps is not None:
        exif[0x8825] = gps
    buf = io.BytesIO()
    Image.new("RGB", (64, 48), (90, 120, 60)).save(buf, "JPEG", exif=exif.tobytes(),
                                                    **({"xmp": xmp} if xmp else {}))
    return buf.getvalue()


def test_pillow_exif_and_dji_xmp():
    data = photo({1: "S", 2: (33.0, 26.0, 24.0), 3: "W", 4: (70.0, 36.0, 36.0), 5: b"\x00", 6: 612.5}, DJI_XMP)
    t = read_geotags(data)
    assert t.problems == []
    assert t.values["latitude"] == pytest.approx(-(33 + 26 / 60 + 24 / 3600))
    assert t.values["longitude"] == pytest.approx(-(70 + 36 / 60 + 36 / 3600))
    assert t.values["gps_altitude_m"] == pytest.approx(612.5)
    assert t.values["relative_altitude_m"] == pytest.approx(30.2)
    assert t.values["gimbal_yaw_deg"] == pytest.approx(-37.5)
    assert t.values["gimbal_pitch_deg"] == pytest.approx(-89.9)  # element form
    assert t.values["model"] == "FC6310" and t.values["focal_length_mm"] == pytest.approx(8.8)
    assert t.sources["relative_altitude_m"] == "xmp RelativeAltitude"
    assert t.sources["latitude"] == "exif GPSLatitude"
    geo = georeference(t, {}, 5472, 3648)
    assert geo["status"] == "known" and geo["footprint_metric"]["crs"] == "EPSG:32719"
    assert geo["centre"] == pytest.approx([t.values["longitude"], t.values["latitude"]])
    assert not any("sea level" in n for n in geo["notes"])  # the relative altitude was there


def test_gps_altitude_alone_is_not_taken_for_height_above_ground():
    t = read_geotags(photo({1: "N", 2: (10.0, 0.0, 0.0), 3: "E", 4: (10.0, 0.0, 0.0), 6: 450.0}))
    geo = georeference(t, {}, 64, 48)
    assert geo["values"]["altitude_agl_m"] is None and geo["footprint"] is None
    assert any("above sea level" in n for n in geo["notes"])


def test_broken_and_missing_tags_are_said():
    t = read_geotags(photo({1: "N", 2: (95.0, 0.0, 0.0), 3: "E", 4: (10.0, 0.0, 0.0)},
                           DJI_XMP.replace(b'"+30.20"', b'"thirty"'), focal=0))
    assert "latitude" not in t.values and "longitude" not in t.values  # half a position is none
    assert "relative_altitude_m" not in t.values and t.values["gimbal_yaw_deg"] == pytest.approx(-37.5)
    text = " | ".join(t.problems)
    assert "GPSLatitude" in text and "only one of latitude and longitude" in text
    assert "XMP RelativeAltitude 'thirty' is not a number" in text
    assert "FocalLength" in text


def test_malformed_xmp_and_no_exif():
    t = read_geotags(photo(None, b'<x:xmpmeta xmlns:x="adobe:ns:meta/"><rdf:RDF></x:xmpmeta>', model=None,
                           focal=None))
    assert t.values == {} and any("not well-formed" in p for p in t.problems)
    assert read_geotags(b"not an image at all").values == {}
    buf = io.BytesIO()
    Image.new("RGB", (8, 8)).save(buf, "PNG")
    assert read_geotags(buf.getvalue()).to_dict() == {"values": {}, "sources": {}, "problems": []}


def test_tags_round_trip_as_json():
    t = read_geotags(photo({1: "N", 2: (1.0, 2.0, 3.0), 3: "E", 4: (4.0, 5.0, 6.0)}, DJI_XMP))
    back = GeoTags.from_dict(t.to_dict())
    assert back == t and math.isfinite(back.values["latitude"])


def test_entity_expansion_in_xmp_is_not_followed():
    """A billion-laughs DOCTYPE before the packet is outside what is parsed; its entities stay undefined."""
    body = ["aaaaaaaaaa"] + [f"&e{i - 1};" * 10 for i in range(1, 9)]
    entities = "".join(f'<!ENTITY e{i} "{text}">' for i, text in enumerate(body))
    lol = f'<?xml version="1.0"?><!DOCTYPE l [{entities}]>'.encode()
    t = read_geotags(photo(None, lol + b'<x:xmpmeta xmlns:x="adobe:ns:meta/" RelativeAltitude="&e8;"></x:xmpmeta>'))
    assert "relative_altitude_m" not in t.values and any("not well-formed" in p for p in t.problems)
