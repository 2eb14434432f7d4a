"""``groundrisk predict ORTHO.tif``: a GeoTIFF the test writes round-trips its CRS, transform and size into every
output COG; the GeoJSON footprint and zones lie inside the raster's bounds; memory stays flat as the raster grows."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import rasterio
from rasterio.transform import from_origin
from rio_cogeo.cogeo import cog_validate
from shapely.geometry import Point, shape

from app.cli import main
from app.geo.raster import read_georeference
from app.risk.taxonomy import LEVELS

CRS = "EPSG:32633"
GSD_M = 0.05


def write_ortho(path: Path, width: int, height: int, alpha_corner: bool = True, crs: str = CRS,
                gsd: float = GSD_M, alpha: bool = True) -> Path:
    """An RGB + alpha GeoTIFF of smooth structure (tiled, written block by block: never whole in memory); RGB
    alone (every pixel inside the mosaic) without ``alpha``."""
    transform = from_origin(390_000.0, 5_820_000.0, gsd, gsd) if crs == CRS else from_origin(13.4, 52.5, gsd, gsd)
    with rasterio.open(path, "w", driver="GTiff", width=width, height=height, count=4 if alpha else 3,
                       dtype="uint8", crs=crs, transform=transform, tiled=True, blockxsize=256, blockysize=256,
                       compress="deflate") as dst:
        for _, win in dst.block_windows(1):
            y, x = np.mgrid[win.row_off:win.row_off + win.height, win.col_off:win.col_off + win.width]
            rgb = np.stack([(x * 0.8) % 256, (y * 1.2) % 256, ((x + y) * 0.5) % 256]).astype(np.uint8)
            if not alpha:
                dst.write(rgb, window=win)
                continue
            mask = np.full((win.height, win.width), 255, np.uint8)
            if alpha_corner:
                mask[(x < width // 5) & (y < height // 5)] = 0  # outside the mosaic
            dst.write(np.concatenate([rgb, mask[None]]), window=win)
        interp = rasterio.enums.ColorInterp
        dst.colorinterp = [interp.red, interp.green, interp.blue] + ([interp.alpha] if alpha else [])
    return path


def test_predict_orthomosaic_round_trips_the_georeference(tmp_path, tiny_model, monkeypatch):
    monkeypatch.setenv("GROUNDRISK_MODEL", str(tiny_model))
    src = write_ortho(tmp_path / "site.tif", 900, 700)
    out = tmp_path / "out"
    assert main(["predict", str(src), "--out", str(out), "--threads", "1", "--window-px", "384",
                 "--zone-radius-m", "1.5"]) == 0
    with rasterio.open(src) as s:
        crs, transform, size = s.crs, s.transform, (s.width, s.height)
    for name in ("class", "risk", "confidence"):
        path = out / f"site.{name}.tif"
        valid, errors, _ = cog_validate(path, quiet=True)
        assert valid, errors
        with rasterio.open(path) as o:
            assert (o.crs, o.transform, (o.width, o.height)) == (crs, transform, size)
            assert o.overviews(1), "a COG carries overviews"
            corner = o.read(1, window=((0, 100), (0, 100)))
            if name != "confidence":
                assert (corner == 255).all(), "outside the mosaic stays unknown"
            else:
                assert (corner == 0).all()
    with rasterio.open(out / "site.risk.tif") as o:
        risk = o.read(1)
        palette = o.colormap(1)
    assert [palette[lv.level][:3] for lv in LEVELS] == [tuple(lv.color) for lv in LEVELS]  # opens coloured in QGIS
    inside = risk[300:, 300:]
    assert set(np.unique(inside)) <= set(range(6)) | set(range(11, 16))
    info = json.loads((out / "site.json").read_text())
    assert info["georeference"]["crs"] == CRS and info["georeference"]["gsd_cm"] == pytest.approx(5.0, rel=1e-3)
    assert info["windows"] == 3 * 2 and info["scale"]["gsd_source"] == "geotransform"
    assert info["seen_share"] == pytest.approx(1 - (180 * 140) / (900 * 700), abs=1e-3)
    fc = json.loads((out / "site.geojson").read_text())
    footprint = [f for f in fc["features"] if f["properties"]["kind"] == "footprint"]
    assert len(footprint) == 1
    ring = np.array(footprint[0]["geometry"]["coordinates"][0])
    # UTM 33N easting 390 km, northing 5820 km: about 13.4 E, 52.5 N; the ring's lon/lat span is 45 m x 35 m
    assert 13.3 < ring[:, 0].min() < ring[:, 0].max() < 13.5 and 52.4 < ring[:, 1].min() < ring[:, 1].max() < 52.6
    with rasterio.open(src) as s:
        geo = read_georeference(src)
        lons, lats = geo.pixel_to_wgs84([0, s.width], [0, s.height])
    assert ring[:, 0].min() == pytest.approx(min(lons), abs=1e-5)
    poly = shape(footprint[0]["geometry"])
    people = footprint[0]["properties"]["expected_people"]
    assert people == info["expected_people"] and 0 < people["low"] < people["expected"] < people["high"]
    assert people["seen_km2"] == pytest.approx(info["seen_share"] * 900 * 700 * GSD_M ** 2 / 1e6)
    # one window over the whole raster counts the same people: the cores neither overlap nor leave gaps
    assert main(["predict", str(src), "--out", str(tmp_path / "one"), "--threads", "1", "--window-px", "1024"]) == 0
    whole = json.loads((tmp_path / "one" / "site.json").read_text())
    assert whole["windows"] == 1
    assert whole["expected_people"]["expected"] == pytest.approx(people["expected"], rel=0.05)
    with rasterio.open(out / "site.class.tif") as a, rasterio.open(tmp_path / "one" / "site.class.tif") as b:
        agree = float((a.read(1) == b.read(1)).mean())
    print(f"class agreement, 6 windows vs 1: {agree:.4f}")
    assert agree > 0.97, "window seams change few pixels"
    zones = [f for f in fc["features"] if f["properties"]["kind"] == "landing_zone"]
    assert len(zones) == len(info["landing_zones"])
    for z in zones:
        assert poly.contains(Point(z["geometry"]["coordinates"]))
        assert z["properties"]["radius_m"] == pytest.approx(1.5)
    for z in info["landing_zones"]:
        assert not (z["x"] < 180 and z["y"] < 140), "no zone outside the mosaic"
    objects = [f for f in fc["features"] if f["properties"]["kind"] == "probable_object"]
    print(f"probable objects: {len(objects)} in 6 windows, {len(whole['probable_objects'])} in one")
    assert len(objects) == len(info["probable_objects"]) > 0
    found = info["probable_objects"]
    lons, lats = geo.pixel_to_wgs84([o["x"] for o in found], [o["y"] for o in found])
    for f, o, lon, lat in zip(objects, found, lons, lats):
        assert poly.contains(Point(f["geometry"]["coordinates"])) and not (o["x"] < 180 and o["y"] < 140)
        np.testing.assert_allclose(f["geometry"]["coordinates"], [lon, lat], atol=1e-8)
        assert f["properties"]["area_m2"] == pytest.approx(o["pixels"] * GSD_M ** 2, rel=1e-3)


def test_geographic_crs_gsd_in_metres(tmp_path):
    src = write_ortho(tmp_path / "deg.tif", 64, 64, alpha_corner=False, crs="EPSG:4326", gsd=1e-6)
    geo = read_georeference(src)
    # 1e-6 deg: 0.111 m of latitude, 0.111 * cos(52.5 deg) = 0.068 m of longitude; the GSD is their mean
    assert geo.gsd_m == pytest.approx((0.11132 + 0.11132 * np.cos(np.radians(52.5))) / 2, rel=5e-3)


def test_not_georeferenced_tiff_is_a_plain_image(tmp_path, tiny_model, monkeypatch):
    import cv2

    monkeypatch.setenv("GROUNDRISK_MODEL", str(tiny_model))
    plain = tmp_path / "plain.tif"
    cv2.imwrite(str(plain), np.full((64, 96, 3), 120, np.uint8))
    assert main(["predict", str(plain), "--out", str(tmp_path / "o"), "--threads", "1"]) == 0
    assert (tmp_path / "o" / "plain.risk.png").exists() and not (tmp_path / "o" / "plain.risk.tif").exists()


def test_16_bit_orthomosaic_is_refused_by_name(tmp_path, tiny_model, monkeypatch, capsys):
    monkeypatch.setenv("GROUNDRISK_MODEL", str(tiny_model))
    path = tmp_path / "dem.tif"
    with rasterio.open(path, "w", driver="GTiff", width=32, height=32, count=1, dtype="uint16", crs=CRS,
                       transform=from_origin(390_000.0, 5_820_000.0, 1, 1)) as dst:
        dst.write(np.zeros((1, 32, 32), np.uint16))
    assert main(["predict", str(path), "--out", str(tmp_path / "o"), "--threads", "1"]) == 2
    assert "uint16 samples; an 8-bit RGB orthomosaic is expected" in capsys.readouterr().err
    assert not list((tmp_path / "o").glob("*.tif"))


PEAK = """
import sys
from app.cli import main
rc = main(["predict", sys.argv[1], "--out", sys.argv[2], "--threads", "1", "--window-px", "512", "--zone-top", "1"])
hwm = next(line for line in open("/proc/self/status") if line.startswith("VmHWM:"))
print(int(hwm.split()[1]) // 1024, rc)
"""
# VmHWM, not ru_maxrss: Linux keeps ru_maxrss across fork + exec, so a child of a large pytest process would
# report the parent's resident size (2.3 GB seen at the end of a full run) instead of its own peak


def _peak_mb(tmp_path: Path, src: Path, model: Path) -> int:
    env = {"GROUNDRISK_MODEL": str(model), "PATH": "/usr/bin:/bin", "OMP_NUM_THREADS": "1"}
    done = subprocess.run([sys.executable, "-c", PEAK, str(src), str(tmp_path / src.stem)], capture_output=True,
                          text=True, env=env, cwd=Path(__file__).resolve().parents[2], check=True)
    peak, rc = done.stdout.split()
    assert rc == "0", done.stderr
    return int(peak)


def test_peak_memory_is_flat_as_the_raster_grows(tmp_path, tiny_model):
    """1 k and 3 k squared (1 and 9.4 Mpx): a whole-raster pipeline would hold at least 9.4 Mpx x (3 RGB + 4
    confidence + 4 upsampled logit plane + 3 maps) bytes, about 130 MB more for the larger; windowed, the peaks
    differ by less than 40 MB."""
    small = _peak_mb(tmp_path, write_ortho(tmp_path / "small.tif", 1024, 1024), tiny_model)
    large = _peak_mb(tmp_path, write_ortho(tmp_path / "large.tif", 3072, 3072), tiny_model)
    print(f"peak RSS {small} MB (1 Mpx), {large} MB (9.4 Mpx)")
    assert large - small < 40, (small, large)
    assert large < 1500


def test_predict_geotagged_photo_writes_its_footprint(tmp_path, tiny_model, monkeypatch):
    from tests.geo.test_geo_footprint import DJI_XMP, photo

    monkeypatch.setenv("GROUNDRISK_MODEL", str(tiny_model))
    src = tmp_path / "dji.jpg"
    src.write_bytes(photo({1: "N", 2: (47.0, 23.0, 51.72), 3: "E", 4: (8.0, 32.0, 44.16)}, DJI_XMP))
    out = tmp_path / "out"
    table = json.loads((Path(__file__).parents[2] / "app/risk/data/default_risk_table.json").read_text())
    for entry in table["entries"]:
        entry["level"] = 0  # flat safe ground whatever the tiny model says: room for landing zones
    (tmp_path / "flat.json").write_text(json.dumps(table))
    assert main(["predict", str(src), "--out", str(out), "--threads", "1", "--zone-radius-px", "3",
                 "--sensor-width-mm", "13.2", "--risk-table", str(tmp_path / "flat.json"), "--rule", "argmax"]) == 0
    info = json.loads((out / "dji.json").read_text())
    assert info["georeference"]["sources"]["sensor_width_mm"] == "flight sensor width"
    fc = json.loads((out / "dji.geojson").read_text())
    (foot,) = [f for f in fc["features"] if f["properties"]["kind"] == "footprint"]
    poly = shape(foot["geometry"])
    assert poly.contains(Point(8 + 32 / 60 + 44.16 / 3600, 47 + 23 / 60 + 51.72 / 3600))
    zones = [f for f in fc["features"] if f["properties"]["kind"] == "landing_zone"]
    assert len(zones) == len(info["landing_zones"]) > 0
    assert all(poly.contains(Point(z["geometry"]["coordinates"])) for z in zones)
    plain = tmp_path / "plain.jpg"
    plain.write_bytes(photo(None))
    assert main(["predict", str(plain), "--out", str(out), "--threads", "1"]) == 0
    assert not (out / "plain.geojson").exists()
    assert json.loads((out / "plain.json").read_text())["georeference"]["status"] == "unknown"
