"""An orthomosaic run's people grid (issue 37 item 5): on a GeoTIFF the test writes (1100 x 700 px at 1.8 cm/px, an
alpha corner outside the mosaic) run through the shipped model in 384 px windows (so windows and the grid's 512 px
blocks do not line up), every window's part of the grid crosses the fan-out's file transport
(:meth:`WindowResult.save` / ``load``, what a Celery worker hands back) unchanged; the blocks add up to each window's
expected people and to the whole mosaic's, and their seen pixels are the risk COG's known cells block by block; and
:func:`app.geo.volume.block_shares_inside` gives, for a triangle over the raster, each block's share of seen cells
inside it as counted by hand, pixel centre by pixel centre."""

from __future__ import annotations

import json
import math
from types import SimpleNamespace

import numpy as np
import pytest
import rasterio
import shapely
from shapely.geometry import Polygon, mapping

from app.geo.footprint import WGS84, transformer
from app.geo.orthomosaic import BLOCK_PX, WindowResult, block_px, local_windows, people_grid, predict_orthomosaic
from app.geo.raster import read_georeference
from app.geo.volume import block_shares_inside
from app.ml.segmenter import Segmenter
from app.ml.shipped import resolve_model
from app.risk.buffers import DEFAULT as DEFAULT_BUFFERS
from app.risk.decision import default_rule
from app.risk.density import FOOTPRINT_RANGE_M2, PERSON_FOOTPRINT_M2
from app.risk.tables import default_table
from app.risk.taxonomy import IGNORE_INDEX
from app.risk.zone_params import ZoneParams
from tests.geo.test_geo_orthomosaic import write_ortho

W, H, GSD, WINDOW = 1100, 700, 0.018, 384


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """The raster run by the shipped model, each window through save/load; the windows as computed and as loaded."""
    base = tmp_path_factory.mktemp("ortho-people")
    src = write_ortho(base / "site.tif", W, H, gsd=GSD)
    here = (Segmenter.from_path(resolve_model(), threads=1), default_table(), default_rule(), DEFAULT_BUFFERS,
            ZoneParams(radius_m=1.0))
    local = local_windows(*here)
    computed, loaded = [], []

    def through_files(path, pairs):
        for one in local(path, pairs):
            computed.append(SimpleNamespace(n=one.n, people=one.people.copy(), blocks=one.blocks.copy(),
                                            block_at=one.block_at))
            one.save(base / f"{one.n}.npz")
            loaded.append(WindowResult.load(base / f"{one.n}.npz"))
            yield loaded[-1]

    out = base / "out"
    out.mkdir()
    info = predict_orthomosaic(src, out, "site", *here, window=WINDOW, run_windows=through_files)
    return SimpleNamespace(info=info, computed=computed, loaded=loaded, src=src, risk=out / "site.risk.tif")


def test_the_grid_crosses_the_fan_outs_files_unchanged(run):
    assert len(run.computed) == len(run.loaded) == math.ceil(W / WINDOW) * math.ceil(H / WINDOW)
    for a, b in zip(run.computed, run.loaded):
        assert b.blocks.dtype == np.float64 and np.array_equal(a.blocks, b.blocks) and a.block_at == b.block_at
        assert a.blocks.shape[1:] in {(1, 1), (1, 2), (2, 1), (2, 2)}  # a 384 px core meets one or two blocks a side


def test_the_blocks_add_up_to_each_window_and_to_the_mosaic(run):
    grid = run.info["people_grid"]
    assert grid["block_px"] == BLOCK_PX == block_px(W, H) and (grid["rows"], grid["cols"]) == (2, 3)
    assert grid["pixel_m2"] == pytest.approx(GSD ** 2, rel=1e-6)
    assert grid["footprint_m2"] == PERSON_FOOTPRINT_M2 and grid["footprint_range_m2"] == list(FOOTPRINT_RANGE_M2)
    for w in run.computed:  # a window's blocks share out its own person area
        assert w.blocks[0].sum() / PERSON_FOOTPRINT_M2 == pytest.approx(w.people[0], rel=1e-12, abs=1e-15)
    person = np.asarray(grid["person_m2"])
    windows_sum = sum(w.people for w in run.computed)  # the whole mosaic's, as the run adds it up
    people = run.info["expected_people"]
    assert people["expected"] == round(float(windows_sum[0]), 2) and people["expected"] > 0
    got = np.array([person.sum() / PERSON_FOOTPRINT_M2, person.sum() / FOOTPRINT_RANGE_M2[1],
                    person.sum() / FOOTPRINT_RANGE_M2[0]])
    np.testing.assert_allclose(got, windows_sum, rtol=1e-6)  # 6 significant digits a block
    for k, key in enumerate(("expected", "low", "high")):  # the summary's, to its 2 decimals
        assert abs(got[k] - people[key]) <= 0.005 + 1e-6 * got[k], key
    print(f"expected people {people['expected']} on {W}x{H} px; per block:",
          np.round(person / PERSON_FOOTPRINT_M2, 3).tolist())


def test_the_blocks_seen_pixels_are_the_risk_cogs_known_cells(run):
    grid = run.info["people_grid"]
    with rasterio.open(run.risk) as r:
        known = r.read(1) != IGNORE_INDEX
    want = [[int(known[i * 512:(i + 1) * 512, j * 512:(j + 1) * 512].sum()) for j in range(3)] for i in range(2)]
    assert grid["seen_px"] == want
    assert sum(map(sum, want)) == W * H - (W // 5) * (H // 5) == round(run.info["seen_share"] * W * H)


def _lonlat(geo, points_px: list[tuple[float, float]]) -> dict:
    """A GeoJSON polygon (EPSG:4326) through the raster pixel points ``points_px`` (x, y)."""
    a, b, x0, d, e, y0 = geo.transform[:6]
    xs = [x0 + a * x + b * y for x, y in points_px]
    ys = [y0 + d * x + e * y for x, y in points_px]
    lon, lat = transformer(geo.crs, WGS84).transform(xs, ys)
    return mapping(Polygon(zip(lon, lat)))


def test_block_shares_inside_a_triangle_are_the_hand_count(run):
    geo = read_georeference(run.src)
    triangle = [(-50.123, 30.377), (1000.31, 650.73), (80.17, 900.41)]  # oblique edges across several blocks
    shares = block_shares_inside(_lonlat(geo, triangle), run.risk, geo.transform, geo.crs, 512, 2, 3)
    with rasterio.open(run.risk) as r:
        known = r.read(1) != IGNORE_INDEX
    y, x = np.mgrid[0:H, 0:W]
    inside = shapely.contains_xy(Polygon(triangle), x + 0.5, y + 0.5)  # a pixel inside when its centre is
    for i in range(2):
        for j in range(3):
            k = known[i * 512:(i + 1) * 512, j * 512:(j + 1) * 512]
            n = int((k & inside[i * 512:(i + 1) * 512, j * 512:(j + 1) * 512]).sum())
            assert shares[i, j] * k.sum() == pytest.approx(n, abs=1e-6), (i, j)
    assert all(0 < shares[i, j] < 1 for i, j in ((0, 0), (0, 1), (1, 0), (1, 1)))  # crossed by its edges
    assert shares[0, 2] == shares[1, 2] == 0.0  # missed: the triangle ends at x = 1000.3
    whole = block_shares_inside(_lonlat(geo, [(-5, -5), (W + 5, -5), (W + 5, H + 5), (-5, H + 5)]), run.risk,
                                geo.transform, geo.crs, 512, 2, 3)
    assert (whole == 1.0).all()
    away = block_shares_inside(_lonlat(geo, [(W + 10, 0), (W + 90, 0), (W + 90, 80)]), run.risk, geo.transform,
                               geo.crs, 512, 2, 3)
    assert (away == 0.0).all()


def test_block_px_keeps_the_grid_small():
    assert block_px(6000, 4000) == 512  # 24 Mpx: 12 x 8 blocks
    assert block_px(40_000, 40_000) == 2048 and math.ceil(40_000 / 2048) ** 2 <= 1024
    assert block_px(1, 1) == 512
    grid = np.zeros((2, 8, 12))
    grid[0] = np.random.default_rng(0).random((8, 12)) * 12.3456789  # every value at 6 significant digits
    grid[1] = 512 * 512
    size = len(json.dumps(people_grid(grid, 512, GSD)))
    print(f"a 24 Mpx people grid: {size} bytes of JSON")
    assert size < 2500
