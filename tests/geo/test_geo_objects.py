"""Probable people and vehicles as objects (app/geo/objects.py) on crafted maps: one per probable component, its
centroid, areas and expected count against app.risk.density.expected_people; uncertain pixels and specks are no
objects; and the risk mosaic (app/geo/mosaic.py): a grid that holds every footprint, each photo's levels under
it, the worse level where two overlap, the size cap refused with the resolution that fits, a COG with the
palette."""

from __future__ import annotations

import numpy as np
import pytest
import rasterio
from rio_cogeo.cogeo import cog_validate

from app.geo.footprint import footprint_polygons, nadir_corners, transformer
from app.geo.mosaic import Mosaic, MosaicError, risk_colormap
from app.geo.objects import NOT_ASSESSABLE, VEHICLE_NOTE, probable_objects
from app.risk.decision import UNCERTAIN_BASE
from app.risk.density import expected_people
from app.risk.severity import worst
from app.risk.tables import default_table
from app.risk.taxonomy import CLASS_NAMES, IGNORE_INDEX, LEVELS, NUM_CLASSES, PERSON_CLASS_ID

TABLE = default_table()
GRASS, CAR = CLASS_NAMES.index("grass"), CLASS_NAMES.index("car")
H, W, MPP = 200, 300, 0.05


def crafted():
    """A grass map with a person block (rows 40..59, cols 100..131), a car block (rows 120..159, cols 200..259), an
    uncertain person block and a 2 x 2 person speck; probabilities at 1/4 resolution."""
    ids = np.full((H, W), GRASS, np.uint8)
    levels = np.zeros((H, W), np.uint8)
    ids[40:60, 100:132], levels[40:60, 100:132] = PERSON_CLASS_ID, 5
    ids[120:160, 200:260], levels[120:160, 200:260] = CAR, 4
    ids[150:170, 20:40], levels[150:170, 20:40] = PERSON_CLASS_ID, UNCERTAIN_BASE + 5  # not probable
    ids[10:12, 10:12], levels[10:12, 10:12] = PERSON_CLASS_ID, 5  # 0.01 m²: under the 0.05 m² of a person
    probs = np.full((NUM_CLASSES, H // 4, W // 4), 0.01, np.float32)
    probs[PERSON_CLASS_ID, 10:15, 25:33] = 0.9
    probs[CAR, 30:40, 50:65] = 0.7
    return ids, levels, probs


def test_one_object_per_probable_component_with_its_expected_count():
    ids, levels, probs = crafted()
    objs = probable_objects(ids, levels, TABLE.levels, MPP, probs, probs[PERSON_CLASS_ID])
    assert [(o["kind"], o["class"], o["level"]) for o in objs] == [("vehicle", "car", 4), ("person", "person", 5)]
    car, person = objs
    # centroids: the blocks' centres in continuous pixels (pixel i spans i .. i + 1)
    assert (person["x"], person["y"]) == (116.0, 50.0) and (car["x"], car["y"]) == (230.0, 140.0)
    assert person["pixels"] == 20 * 32 and person["area_m2"] == pytest.approx(640 * MPP ** 2)
    assert person["mean_p"] == pytest.approx(0.9, abs=1e-6) and car["mean_p"] == pytest.approx(0.7, abs=1e-6)
    # the block covers cells 10..14 x 25..32 exactly: density's expected count on those cells
    cells = np.zeros(probs.shape[1:], bool)
    cells[10:15, 25:33] = True
    want = expected_people(probs[PERSON_CLASS_ID], (H, W), MPP, inside=cells)
    assert person["expected"]["expected"] == round(want.expected, 2) and want.expected > 0
    assert (person["expected"]["low"], person["expected"]["high"]) == (round(want.low, 2), round(want.high, 2))
    assert person["expected"]["person_m2"] == pytest.approx(0.9 * 640 * MPP ** 2, rel=1e-3)
    assert car["expected"] is None and car["count_note"] == VEHICLE_NOTE


def test_partly_covered_cells_weigh_by_the_pixels_they_hold():
    ids, levels, probs = crafted()
    ids[40:60, 100:132], levels[40:60, 100:132] = GRASS, 0
    ids[41:43, 101:131], levels[41:43, 101:131] = PERSON_CLASS_ID, 5  # 60 px, 0.15 m²; in cells of row 10 only
    (person,) = [o for o in probable_objects(ids, levels, TABLE.levels, MPP, probs, probs[PERSON_CLASS_ID])
                 if o["kind"] == "person"]
    assert person["expected"]["person_m2"] == pytest.approx(0.9 * 60 * MPP ** 2, rel=1e-3)


def test_out_of_domain_objects_have_no_count_and_say_why():
    ids, levels, probs = crafted()
    objs = probable_objects(ids, levels, TABLE.levels, MPP, probs, probs[PERSON_CLASS_ID], NOT_ASSESSABLE)
    (person,) = [o for o in objs if o["kind"] == "person"]
    assert person["expected"] is None and person["count_note"] == NOT_ASSESSABLE
    with pytest.raises(ValueError, match="positive"):
        probable_objects(ids, levels, TABLE.levels, 0.0)


# a flight in UTM zone 32N: two 100 x 50 px photos at 0.1 m/px (10 m x 5 m), the second 6 m east of the first
LON, LAT = 8.5456, 47.3977


def photo_footprint(east_m: float, yaw: float = 0.0) -> dict:
    e, n = transformer("EPSG:4326", "EPSG:32632").transform(LON, LAT)
    lon, lat = transformer("EPSG:32632", "EPSG:4326").transform(e + east_m, n)
    return footprint_polygons(lon, lat, nadir_corners(0.1, 100, 50, yaw))[1]


def test_mosaic_holds_every_footprint_with_the_worse_level_where_they_overlap(tmp_path):
    a, b = photo_footprint(0.0), photo_footprint(6.0)
    mosaic = Mosaic([a, b], [0.1, 0.1])
    assert mosaic.crs == "EPSG:32632" and mosaic.resolution_m == 0.1 and not mosaic.coarsened
    left, top = mosaic.transform.c, mosaic.transform.f
    for f in (a, b):
        ring = np.array(f["coordinates"][0])
        assert left <= ring[:, 0].min() and ring[:, 0].max() <= left + mosaic.width * 0.1
        assert top >= ring[:, 1].max() and ring[:, 1].min() >= top - mosaic.height * 0.1
    assert (mosaic.width, mosaic.height) in ((160, 50), (161, 50), (160, 51), (161, 51))  # 16 m x 5 m, snapped
    one, two = np.full((50, 100), 1, np.uint8), np.full((50, 100), 3, np.uint8)
    two[:, :20] = UNCERTAIN_BASE + 3  # uncertain 3 over a's 1: worse; under b's own 3 elsewhere
    mosaic.paint(one, a)
    mosaic.paint(two, b)

    def at(f: dict, col: float, row: float) -> int:
        """The mosaic's value under pixel (col, row) of the photo with footprint ``f``."""
        ring = np.array(f["coordinates"][0])
        x = ring[0] + (col + 0.5) / 100 * (ring[1] - ring[0]) + (row + 0.5) / 50 * (ring[3] - ring[0])
        c, r = ~mosaic.transform @ tuple(x)
        return int(mosaic.grid[int(r), int(c)])

    assert at(a, 10, 25) == 1  # a alone
    assert at(b, 90, 25) == 3  # b alone
    assert at(a, 70, 25) == UNCERTAIN_BASE + 3  # the overlap (a's cols 60..99 = b's 0..39): uncertain 3 beats 1
    assert at(b, 30, 25) == 3  # probable 3 from b over a's 1
    mosaic.paint(np.full((50, 100), 3, np.uint8), a)  # a probable 3 now beats the uncertain 3
    assert at(a, 70, 25) == 3
    assert (mosaic.grid == IGNORE_INDEX).sum() < 0.05 * mosaic.grid.size  # only the snapped edges are unseen

    path = tmp_path / "m.tif"
    mosaic.write(path, {"GROUNDRISK_TEST": "yes"})
    assert cog_validate(path, quiet=True)[0]
    with rasterio.open(path) as src:
        assert src.crs.to_epsg() == 32632 and src.nodata == IGNORE_INDEX and src.tags()["GROUNDRISK_TEST"] == "yes"
        assert tuple(src.transform)[:6] == tuple(mosaic.transform)[:6]
        np.testing.assert_array_equal(src.read(1), mosaic.grid)
        cmap = src.colormap(1)
        assert cmap[5][:3] == LEVELS[5].color and cmap[UNCERTAIN_BASE + 5][:3] == LEVELS[5].color


def test_worst_ranks_uncertain_between_levels_and_nodata_last():
    cur = np.array([255, 1, 3, UNCERTAIN_BASE + 3, 4], np.uint8)
    new = np.array([0, UNCERTAIN_BASE + 2, UNCERTAIN_BASE + 3, 3, UNCERTAIN_BASE + 3], np.uint8)
    assert worst(cur, new).tolist() == [0, UNCERTAIN_BASE + 2, 3, 3, 4]
    assert risk_colormap()[255] == (255, 255, 255)


def test_mosaic_size_cap_is_refused_with_the_resolution_that_fits():
    a = photo_footprint(0.0, yaw=37.0)
    with pytest.raises(MosaicError, match=r"over the limit of 0 Mpx: ask for resolution_m of at least 0\.\d+") as e:
        Mosaic([a], [0.1], resolution_m=0.1, max_px=2_000)
    fits = float(str(e.value).rsplit(" ", 1)[1])
    assert Mosaic([a], [0.1], resolution_m=fits, max_px=2_000).grid.size <= 2_000
    auto = Mosaic([a], [0.1], max_px=2_000)
    assert auto.coarsened and auto.grid.size <= 2_000 and auto.resolution_m > 0.1
    with pytest.raises(MosaicError, match="no footprint"):
        Mosaic([], [])


def test_predict_writes_a_geotagged_photos_objects_into_its_geojson(tmp_path, tiny_model, monkeypatch):
    import json

    from app.cli import main
    from app.geo.footprint import pixel_to_wgs84
    from tests.web.test_geo_exports import geotagged_jpeg

    monkeypatch.setenv("GROUNDRISK_MODEL", str(tiny_model))
    (tmp_path / "tagged.jpg").write_bytes(geotagged_jpeg(w=600, h=400))
    assert main(["predict", str(tmp_path / "tagged.jpg"), "--out", str(tmp_path / "out"), "--threads", "1"]) == 0
    info = json.loads((tmp_path / "out" / "tagged.json").read_text())
    fc = json.loads((tmp_path / "out" / "tagged.geojson").read_text())
    points = [f for f in fc["features"] if f["properties"]["kind"] == "probable_object"]
    found = info["probable_objects"]
    print(f"probable objects: {len(found)}")
    assert len(points) == len(found) > 0
    lons, lats = pixel_to_wgs84(info["georeference"], 600, 400, [o["x"] for o in found], [o["y"] for o in found])
    gsd = info["georeference"]["gsd_cm"] / 100
    for f, o, lon, lat in zip(points, found, lons, lats):
        np.testing.assert_allclose(f["geometry"]["coordinates"], [lon, lat], atol=1e-8)
        assert f["properties"]["area_m2"] == pytest.approx(o["pixels"] * gsd ** 2, rel=1e-3)
        assert (o["expected"] is None) == (o["class"] != "person")


def test_mosaic_command_draws_predicts_photos_and_names_what_it_cannot(tmp_path, tiny_model, monkeypatch, capsys):
    import json

    import cv2

    from app.cli import main
    from tests.web.test_geo_exports import geotagged_jpeg, plain_jpeg

    monkeypatch.setenv("GROUNDRISK_MODEL", str(tiny_model))
    (tmp_path / "a.jpg").write_bytes(geotagged_jpeg())
    (tmp_path / "b.jpg").write_bytes(geotagged_jpeg(lon=LON + 20 / 75_370))  # ~20 m east
    (tmp_path / "plain.jpg").write_bytes(plain_jpeg())
    out = tmp_path / "out"
    assert main(["predict", *(str(tmp_path / n) for n in ("a.jpg", "b.jpg", "plain.jpg")), "--out", str(out),
                 "--threads", "1"]) == 0
    assert main(["mosaic", str(out), "--out", str(tmp_path / "flight.tif")]) == 2  # plain.jpg has no footprint
    assert "plain.json error: no footprint" in capsys.readouterr().err
    geo = {n: json.loads((out / f"{n}.json").read_text())["georeference"] for n in ("a", "b")}
    with rasterio.open(tmp_path / "flight.tif") as src:
        assert src.crs.to_epsg() == 32632 and src.res[0] == pytest.approx(geo["a"]["gsd_cm"] / 100)
        assert json.loads(src.tags()["GROUNDRISK_SOURCES"]) == ["a.json", "b.json"]
        grid = src.read(1)
        for n in ("a", "b"):  # the centre pixel of each photo: its level, or the other's where that is worse
            ring = np.array(geo[n]["footprint_metric"]["coordinates"][0])
            r, c = src.index(*(ring[0] + 150.5 / 300 * (ring[1] - ring[0]) + 100.5 / 200 * (ring[3] - ring[0])))
            own = cv2.imread(str(out / f"{n}.risk.png"), cv2.IMREAD_UNCHANGED)[100, 150]
            assert worst(np.array([grid[r, c]], np.uint8), np.array([own], np.uint8))[0] == grid[r, c]
    assert main(["mosaic", str(out / "a.json"), "--out", str(tmp_path / "x.tif"), "--resolution-m", "0.0001"]) == 2
    assert "ask for resolution_m of at least" in capsys.readouterr().err
