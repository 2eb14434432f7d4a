"""The operational volume (app/geo/volume.py): GeoJSON and KML polygons in, refusals that say why, and the share
of it the footprints cover, against areas worked by hand in metres."""

from __future__ import annotations

import json

import pytest
from shapely.geometry import shape

from app.geo.footprint import WGS84, transformer
from app.geo.volume import VolumeError, coverage, parse_volume

CRS = "EPSG:32632"
E0, N0 = 465_000.0, 5_250_000.0


def square(e: float, n: float, side: float) -> list[list[float]]:
    """A square ring ``side`` metres wide with its south-west corner at (e, n) in UTM 32N, as lon/lat."""
    lon, lat = transformer(CRS, WGS84).transform([e, e + side, e + side, e, e], [n, n, n + side, n + side, n])
    return [[float(x), float(y)] for x, y in zip(lon, lat)]


def polygon(ring) -> dict:
    return {"type": "Polygon", "coordinates": [ring]}


def kml(*rings, holes=()) -> bytes:
    def coords(r):
        return " ".join(f"{x},{y},0" for x, y in r)
    inner = "".join(f"<innerBoundaryIs><LinearRing><coordinates>{coords(h)}</coordinates></LinearRing>"
                    f"</innerBoundaryIs>" for h in holes)
    marks = "".join(f"<Placemark><Polygon><outerBoundaryIs><LinearRing><coordinates>{coords(r)}</coordinates>"
                    f"</LinearRing></outerBoundaryIs>{inner}</Polygon></Placemark>" for r in rings)
    return f'<?xml version="1.0"?><kml xmlns="http://www.opengis.net/kml/2.2"><Document>{marks}</Document></kml>'.encode()


def test_geojson_feature_collection_and_kml_give_the_same_polygon():
    ring = square(E0, N0, 200)
    fc = {"type": "FeatureCollection", "features": [{"type": "Feature", "properties": {}, "geometry": polygon(ring)},
                                                    {"type": "Feature", "geometry": {"type": "Point",
                                                                                     "coordinates": ring[0]}}]}
    a = shape(parse_volume(json.dumps(fc).encode()))
    b = shape(parse_volume(kml(ring)))
    assert a.equals(b) and a.geom_type == "Polygon"


def test_coverage_by_hand():
    # a 200 m square volume; footprints: a 100 m square inside it (1/4) and a 100 m square half outside (1/8)
    vol = parse_volume(kml(square(E0, N0, 200)))
    feet = [polygon(square(E0 + 20, N0 + 20, 100)), polygon(square(E0 + 150, N0 + 50, 100))]
    inside = transformer(CRS, WGS84).transform(E0 + 50, N0 + 50)
    outside = transformer(CRS, WGS84).transform(E0 + 300, N0 + 50)
    got = coverage(vol, feet, [inside, outside])
    assert got["crs"] == CRS
    assert got["area_m2"] == pytest.approx(40_000, rel=1e-4)
    assert got["covered_m2"] == pytest.approx(10_000 + 5_000, rel=1e-4)
    assert got["covered_share"] == pytest.approx(15_000 / 40_000, rel=1e-4)
    assert got["points_inside"] == 1
    unseen = shape(got["not_seen"])
    assert unseen.is_valid and not unseen.is_empty


def test_kml_hole_is_kept_and_nothing_seen_is_said():
    vol = parse_volume(kml(square(E0, N0, 200), holes=[square(E0 + 50, N0 + 50, 100)]))
    got = coverage(vol, [])
    assert got["area_m2"] == pytest.approx(30_000, rel=1e-4)
    assert got["covered_share"] == 0.0 and shape(got["not_seen"]).area == pytest.approx(shape(vol).area)


@pytest.mark.parametrize("data, message", [
    (b'{"type": "Point", "coordinates": [1, 2]}', "no polygon found"),
    (b"{not json", "not JSON"),
    (b"<kml><Document><Placemark>", "neither GeoJSON nor well-formed KML"),
    (b'<kml><Polygon><outerBoundaryIs><LinearRing><coordinates>1,2 x,y</coordinates></LinearRing></outerBoundaryIs>'
     b'</Polygon></kml>', "not lon,lat"),
    (json.dumps(polygon([[0, 0], [10, 10], [10, 0], [0, 10], [0, 0]])).encode(), "not a valid polygon"),
    (json.dumps(polygon([[465000, 5250000], [465100, 5250000], [465100, 5250100], [465000, 5250000]])).encode(),
     "outside longitude/latitude"),
    (b'{"type": "Polygon", "coordinates": [[1, 2]]}', "unusable coordinates"),
    (b" " * (5 * 1024 * 1024 + 1), "larger than 5 MB"),
])
def test_refusals_say_why(data, message):
    with pytest.raises(VolumeError, match=message):
        parse_volume(data)
