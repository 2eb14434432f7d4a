"""The operational volume (app/geo/volume.py): GeoJSON and KML polygons in, refusals that say why, and the share
of it the footprints cover, against areas worked by hand in metres."""

from __future__ import annotations

import json

import numpy as np
import pytest
from shapely.geometry import shape

from app.geo.footprint import WGS84, transformer
from app.geo.volume import VolumeError, contains, coverage, parse_volume, pixel_mask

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


def test_pixel_mask_lays_the_volume_on_the_photo_grid():
    # a photo footprint 100 m square, north up (top-left first); the volume: its west 40 m and beyond, with a hole
    tl, tr, br, bl = (E0, N0 + 100), (E0 + 100, N0 + 100), (E0 + 100, N0), (E0, N0)
    georef = {"footprint_metric": {"crs": CRS, "coordinates": [[tl, tr, br, bl, tl]]}}
    vol = parse_volume(kml(square(E0 - 60, N0, 100), holes=[square(E0 + 10, N0 + 40, 10)]))
    mask = pixel_mask(vol, georef, (10, 20))  # cells 5 m wide, 10 m high
    expected = np.zeros((10, 20), bool)
    expected[:, :8] = True  # the west 40 m: 8 columns of 5 m
    expected[5, 2:4] = False  # the hole: 10 m x 10 m, 40-50 m north of the bottom edge
    np.testing.assert_array_equal(mask, expected)
    # a coarser grid, and a point test on the same volume
    assert pixel_mask(vol, georef, (4, 4))[:, :2].all() and not pixel_mask(vol, georef, (4, 4))[:, 2:].any()
    points = [transformer(CRS, WGS84).transform(E0 + x, N0 + y) for x, y in ((30, 70), (15, 45), (60, 70))]
    assert contains(vol, points) == [True, False, False]  # inside; in the hole; east of the volume


def test_people_inside_count_only_the_cells_inside():
    from app.risk.density import PERSON_FOOTPRINT_M2, count_people, expected_people
    from app.risk.taxonomy import PERSON_CLASS_ID

    prob = np.zeros((10, 20), np.float32)
    prob[:, :10], prob[:, 10:] = 0.2, 0.6
    inside = np.zeros((10, 20), bool)
    inside[:, :5] = True
    got = expected_people(prob, (40, 80), 0.5, inside=inside)  # each cell 4x4 px of 0.25 m²: 4 m²
    assert got.area_km2 == pytest.approx(50 * 4 / 1e6)
    assert got.expected == pytest.approx(50 * 0.2 * 4 / PERSON_FOOTPRINT_M2)
    ids = np.zeros((40, 80), np.uint8)
    ids[0:4, 0:4] = ids[10:14, 18:24] = ids[30:34, 60:64] = PERSON_CLASS_ID  # the second crosses the edge
    edge = np.zeros((40, 80), bool)
    edge[:, :20] = True
    count = count_people(ids, 0.5, inside=edge)
    assert count.people == 2 and count.area_km2 == pytest.approx(40 * 20 * 0.25 / 1e6)
    assert count_people(ids, 0.5).people == 3
