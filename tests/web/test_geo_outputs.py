"""The flight's geographic outputs beyond footprints and zones, through the API on real stored maps: probable
people and vehicles as points in export.geojson / export.kml (a crafted person on a geotagged photo lands where
hand computation puts it, its expected count is app.risk.density's; out of domain: no count, said), and the
risk GeoTIFF mosaic export.tif (its grid holds every footprint, pixels under a photo carry that photo's risk
layer, overlaps the worse level; the size cap and an empty flight refused with a clear 4xx)."""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import cv2
import numpy as np
import pytest
from rasterio.io import MemoryFile
from rio_cogeo.cogeo import cog_validate
from shapely.geometry import Point, shape
from sqlalchemy import update

from app import models
from app.geo.footprint import transformer
from app.geo.objects import NOT_ASSESSABLE
from app.maps import layers
from app.risk.density import expected_people
from app.risk.render import encode_png
from app.risk.taxonomy import CLASS_NAMES, LEVELS, NUM_CLASSES, PERSON_CLASS_ID
from app.storage import Storage
from tests.web.conftest import connect, grass_prediction
from tests.web.test_geo_exports import LAT, LON, geotagged_jpeg, upload

GRASS, CAR = CLASS_NAMES.index("grass"), CLASS_NAMES.index("car")
W, H = 300, 200
GSD = 30.2 * 13.2 / (8.8 * 300)  # the geotagged photo's: 30.2 m above ground, 13.2 mm sensor, 8.8 mm lens
YAW = -37.5  # its DJI XMP GimbalYawDegree


def probabilities(*blocks: tuple[int, tuple[slice, slice]]) -> np.ndarray:
    """(C, 50, 75) probabilities (1/4 resolution): grass 0.77 everywhere, ``class`` 0.9 on each block of cells."""
    probs = np.full((NUM_CLASSES, H // 4, W // 4), 0.01, np.float32)
    probs[GRASS] = 0.77
    for cid, (rows, cols) in blocks:
        probs[:, rows, cols] = 0.1 / (NUM_CLASSES - 1)
        probs[cid, rows, cols] = 0.9
    return probs


def crafted(settings, pred_id: int, blocks: list[tuple[int, tuple[slice, slice]]], **values) -> None:
    """The prediction's stored maps made grass with each (class, full-resolution block); its probabilities say
    the same, the class 0.9 on the block's cells and two cells around (so the rule keeps every block pixel
    probable); ``values``: other columns to set."""
    cells = [(c, (slice(r.start // 4 - 2, r.stop // 4 + 2), slice(k.start // 4 - 2, k.stop // 4 + 2)))
             for c, (r, k) in blocks]
    grass_prediction(settings, pred_id, probabilities(*cells), (H, W))
    ids = np.full((H, W), GRASS, np.uint8)
    for cid, block in blocks:
        ids[block] = cid
    values["mask_sha256"] = Storage(settings.files_dir).put("mask", encode_png(ids))
    with connect(settings) as conn:
        conn.execute(update(models.Prediction).where(models.Prediction.id == pred_id).values(**values))
        conn.commit()


PERSON_BLOCK = (slice(80, 88), slice(200, 216))  # 8 x 16 px, centroid (208, 84)


def test_a_crafted_person_is_a_point_where_hand_computation_puts_it(client, settings):
    flight = client.post("/api/flights", json={"name": "people"}).json()["id"]
    (item,) = upload(client, flight, [("crowd.jpg", geotagged_jpeg())])
    crafted(settings, item["prediction"]["id"], [(PERSON_CLASS_ID, PERSON_BLOCK)])
    fc = client.get(f"/api/flights/{flight}/export.geojson").json()
    (foot,) = [f for f in fc["features"] if f["properties"]["kind"] == "footprint"]
    (person,) = [f for f in fc["features"] if f["properties"]["kind"] == "probable_object"]
    p = person["properties"]
    assert (p["object"], p["class"], p["level"], p["media_id"], p["map"]) == ("person", "person", 5, item["id"],
                                                                             "prediction")
    assert (p["x"], p["y"], p["pixels"]) == (208.0, 84.0, 128) and p["area_m2"] == pytest.approx(128 * GSD ** 2, 1e-3)
    assert fc["properties"]["probable_objects"]["listed"] == 1
    # by hand: 58 px right of and 16 px above the image centre (150, 100), turned by the yaw, from the camera's
    # position in its UTM zone (the footprint's metric CRS)
    dx, dy = (208 - 150) * GSD, (100 - 84) * GSD
    y = math.radians(YAW)
    east, north = dx * math.cos(y) + dy * math.sin(y), -dx * math.sin(y) + dy * math.cos(y)
    e0, n0 = transformer("EPSG:4326", "EPSG:32632").transform(LON, LAT)
    want = transformer("EPSG:32632", "EPSG:4326").transform(e0 + east, n0 + north)
    np.testing.assert_allclose(person["geometry"]["coordinates"], want, atol=2e-8)
    assert shape(foot["geometry"]).contains(Point(person["geometry"]["coordinates"]))
    # the expected count: app.risk.density on the 2 x 4 cells under the block of the stored P(person) (0.9 in
    # 1/255 steps)
    cells = np.zeros((H // 4, W // 4), bool)
    cells[20:22, 50:54] = True
    stored = layers.decode_probs(layers.encode_probs(probabilities((PERSON_CLASS_ID, (slice(18, 24),
                                                                                       slice(48, 56))))))
    got = expected_people(stored[PERSON_CLASS_ID], (H, W), GSD, inside=cells)
    assert p["expected"]["expected"] == round(got.expected, 2) and p["expected"]["low"] == round(got.low, 2)
    assert p["expected"]["high"] == round(got.high, 2) and p["count_note"] is None
    assert p["expected"]["person_m2"] == pytest.approx(230 / 255 * 128 * GSD ** 2, rel=1e-3)  # 0.9 stored

    root = ET.fromstring(client.get(f"/api/flights/{flight}/export.kml").content)
    ns = {"k": "http://www.opengis.net/kml/2.2"}
    (mark,) = [m for m in root.findall(".//k:Placemark", ns) if m.find("k:name", ns).text == "crowd.jpg person 1"]
    assert mark.find("k:styleUrl", ns).text == "#level-5"
    lon, lat = map(float, mark.find("k:Point/k:coordinates", ns).text.split(","))
    assert [lon, lat] == person["geometry"]["coordinates"] and "expected" in mark.find("k:description", ns).text

    crafted(settings, item["prediction"]["id"], [(PERSON_CLASS_ID, PERSON_BLOCK)],
            domain={"in_domain": False, "score": 0.9, "threshold": 0.5, "reasons": ["test"], "notes": []})
    (person,) = [f for f in client.get(f"/api/flights/{flight}/export.geojson").json()["features"]
                 if f["properties"]["kind"] == "probable_object"]
    assert person["properties"]["expected"] is None and person["properties"]["count_note"] == NOT_ASSESSABLE


def _risk_levels(client, media_id: int) -> np.ndarray:
    r = client.get(f"/api/media/{media_id}/data/risk.png")
    assert r.status_code == 200
    return cv2.imdecode(np.frombuffer(r.content, np.uint8), cv2.IMREAD_UNCHANGED)


def test_the_risk_mosaic_holds_every_footprint_and_the_worse_level(client, settings, tmp_path):
    flight = client.post("/api/flights", json={"name": "mosaic"}).json()["id"]
    assert client.get(f"/api/flights/{flight}/export.tif").status_code == 409
    east = 20.0 / (111_320 * math.cos(math.radians(LAT)))  # ~20 m east
    a, b = upload(client, flight, [("a.jpg", geotagged_jpeg()), ("b.jpg", geotagged_jpeg(lon=LON + east))])
    car, person = (slice(90, 110), slice(250, 270)), (slice(90, 110), slice(40, 60))
    crafted(settings, a["prediction"]["id"], [(CAR, car)])  # a's car and b's person lie where both photos look
    crafted(settings, b["prediction"]["id"], [(PERSON_CLASS_ID, person)])
    fc = client.get(f"/api/flights/{flight}/export.geojson").json()
    feet = {f["properties"]["media_id"]: f for f in fc["features"] if f["properties"]["kind"] == "footprint"}

    def lonlat(media_id: int, col: float, row: float) -> tuple[float, float]:
        ring = np.array(feet[media_id]["geometry"]["coordinates"][0])
        return tuple(ring[0] + col / W * (ring[1] - ring[0]) + row / H * (ring[3] - ring[0]))

    for mid, block in ((a["id"], car), (b["id"], person)):
        centre = Point(lonlat(mid, block[1].start + 10, block[0].start + 10))
        assert all(shape(f["geometry"]).contains(centre) for f in feet.values())  # in the overlap

    r = client.get(f"/api/flights/{flight}/export.tif")
    assert r.status_code == 200 and r.headers["content-type"].startswith("image/tiff")
    assert 'filename="flight-' in r.headers["content-disposition"]
    levels = {m["id"]: _risk_levels(client, m["id"]) for m in (a, b)}
    (tmp_path / "mosaic.tif").write_bytes(r.content)
    assert cog_validate(tmp_path / "mosaic.tif", quiet=True)[0]
    with MemoryFile(r.content) as mem, mem.open() as src:
        assert src.crs.to_epsg() == 32632 and src.nodata == 255
        assert src.res[0] == pytest.approx(GSD) and src.tags()["GROUNDRISK_MEDIA"] == f"[{a['id']}, {b['id']}]"
        assert src.colormap(1)[5][:3] == LEVELS[5].color
        grid = src.read(1)
        to_utm = transformer("EPSG:4326", "EPSG:32632")
        for f in feet.values():  # the grid holds every footprint
            xs, ys = to_utm.transform(*np.array(f["geometry"]["coordinates"][0]).T)
            assert src.bounds.left <= xs.min() and xs.max() <= src.bounds.right
            assert src.bounds.bottom <= ys.min() and ys.max() <= src.bounds.top

        def at(media_id: int, col: int, row: int) -> int:
            r_, c_ = src.index(*to_utm.transform(*lonlat(media_id, col + 0.5, row + 0.5)))
            return int(grid[r_, c_])

        only_a, only_b = shape(feet[a["id"]]["geometry"]), shape(feet[b["id"]]["geometry"])
        for mid, other in ((a["id"], only_b), (b["id"], only_a)):
            for col, row in ((10, 10), (10, 190), (150, 100), (290, 10), (290, 190)):
                if other.contains(Point(lonlat(mid, col + 0.5, row + 0.5))):
                    continue  # the worst of both there: below
                assert at(mid, col, row) == levels[mid][row, col], (mid, col, row)
        assert at(a["id"], 260, 100) == levels[a["id"]][100, 260] == 4  # a's car over b's grass
        assert at(b["id"], 50, 100) == levels[b["id"]][100, 50] == 5  # b's person over a's grass

    big = client.get(f"/api/flights/{flight}/export.tif", params={"resolution_m": 0.001})
    assert big.status_code == 422 and "ask for resolution_m of at least" in big.json()["detail"]
    assert client.get(f"/api/flights/{flight}/export.tif", params={"resolution_m": 0}).status_code == 422
    coarse = client.get(f"/api/flights/{flight}/export.tif", params={"resolution_m": 1.0})
    with MemoryFile(coarse.content) as mem, mem.open() as src:
        coarse_grid = src.read(1)
        assert src.res == (1.0, 1.0) and 5 in coarse_grid and 4 in coarse_grid

