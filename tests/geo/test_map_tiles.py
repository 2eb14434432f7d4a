"""Web Mercator map tiles of an orthomosaic's layers (app/geo/map_tiles.py) from real COGs the test writes (a
2000 x 1500 raster at 5 cm/px in UTM 33N, 110 km west of its central meridian, so the grid's convergence is there to
undo, and the same raster in EPSG:4326): at the native zoom a class COG's tile is its cells at the tile pixels'
centres and a risk COG's the worst of the cells each pixel's corners meet, both by a hand transform (pyproj from
EPSG:3857 back to the raster's CRS and pixels, no tile library); single-cell hazards, at the raster's edges too,
are in their tile at every zoom from 0 to the last, and nowhere far from where they lie; outside the raster and its
nodata the tiles are transparent; tiles off the mosaic are NotFound; a low zoom reads a coarse overview; the
TileJSON's zooms and bounds are the raster's by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest
import rasterio
from pyproj import Transformer
from rasterio import Affine
from rasterio.windows import Window

import app.geo.map_tiles as map_tiles
from app.errors import NotFound
from app.geo.raster import CogWriter, gdal_env, read_georeference
from app.risk.decision import UNCERTAIN_BASE
from app.risk.severity import SEVERITY
from app.risk.taxonomy import IGNORE_INDEX
from tests.geo.test_geo_orthomosaic import write_ortho
from tests.geo.test_geo_worst_overviews import write_risk

W, H = 2000, 1500
HALF = 20037508.342789244  # half the Web Mercator world's width, m
U = UNCERTAIN_BASE
HAZARDS = [(5, 777, 1333), (U + 4, 500, 900), (5, H - 1, W - 1), (U + 4, H - 1, 1000), (5, 600, W - 1),
           (5, 0, 1500), (5, 1200, 0)]
"""Single-cell hazards (value, row, col) among zeros: inside, and on the last row and column and the first ones."""


@pytest.fixture(scope="module", params=["EPSG:32633", "EPSG:4326"])
def cogs(request, tmp_path_factory):
    """(georeference, class COG of random ids, risk COG of random levels, hazard COG) over one raster, each with a
    nodata corner."""
    base = tmp_path_factory.mktemp("maptiles")
    crs = request.param
    gsd = 0.05 if crs == "EPSG:32633" else 0.05 / 111_320 / math.cos(math.radians(52.5))
    like = read_georeference(write_ortho(base / "like.tif", W, H, alpha=False, crs=crs, gsd=gsd))
    rng = np.random.default_rng(7)
    ids = rng.integers(0, 24, (H, W), dtype=np.uint8)
    levels = rng.choice(np.array([0, 1, 2, 3, 4, 5, U + 1, U + 3, U + 5], np.uint8), (H, W))
    hazard = np.zeros((H, W), np.uint8)
    for full in (ids, levels, hazard):
        full[:300, :400] = IGNORE_INDEX
    for value, r, c in HAZARDS:
        hazard[r, c] = value
    with gdal_env():
        writer = CogWriter(base / "class.tif", like, IGNORE_INDEX)
        writer.write(Window(0, 0, W, H), ids)
        writer.finish()
    write_risk(base / "risk.tif", like, levels)
    write_risk(base / "hazard.tif", like, hazard)
    return like, (base / "class.tif", ids), (base / "risk.tif", levels), (base / "hazard.tif", hazard)


def _to_raster(like, z: int, x: int, y: int, dx: float, dy: float) -> tuple[np.ndarray, np.ndarray]:
    """(col, row) in raster pixels of the points (dx, dy) of each pixel of tile (z, x, y) (0.5, 0.5: its centre;
    0, 0: its top-left corner), by hand: the tile's EPSG:3857 grid, pyproj to the raster's CRS, the inverse affine."""
    size = 2 * HALF / 2 ** z
    cols, rows = np.meshgrid(np.arange(256) + dx, np.arange(256) + dy)
    mx, my = -HALF + x * size + cols * size / 256, HALF - y * size - rows * size / 256
    east, north = Transformer.from_crs("EPSG:3857", like.crs, always_xy=True).transform(mx, my)
    return ~Affine(*like.transform) * (east, north)


def _tile_of(like, z: int, r: float, c: float) -> tuple[int, int, int, int]:
    """(tile x, tile y, pixel column, pixel row) at zoom z of raster position (row r, col c), by hand."""
    east, north = Affine(*like.transform) * (c, r)
    mx, my = Transformer.from_crs(like.crs, "EPSG:3857", always_xy=True).transform(east, north)
    size = 2 * HALF / 2 ** z
    fx, fy = (mx + HALF) / size, (HALF - my) / size
    return int(fx), int(fy), int((fx % 1) * 256), int((fy % 1) * 256)


def _cell_m(like) -> float:
    """The larger side of the raster's centre cell in EPSG:3857 metres, by hand."""
    to = Transformer.from_crs(like.crs, "EPSG:3857", always_xy=True)
    cols, rows = np.array([W / 2, W / 2 + 1, W / 2]), np.array([H / 2, H / 2, H / 2 + 1])
    (x0, x1, x2), (y0, y1, y2) = to.transform(*(Affine(*like.transform) * (cols, rows)))
    return max(math.hypot(x1 - x0, y1 - y0), math.hypot(x2 - x0, y2 - y0))


def _native(like) -> int:
    """The first zoom whose pixel is no larger than the raster's cell."""
    return next(z for z in range(32) if 2 * HALF / (256 * 2 ** z) <= _cell_m(like))


def test_the_tilejson_gives_the_native_zoom_and_bounds_by_hand(cogs):
    like, (path, _), _, _ = cogs
    native = _native(like)
    assert 2 * HALF / (256 * 2 ** (native - 1)) > _cell_m(like)
    doc = map_tiles.tilejson(path, "/t/{z}/{x}/{y}.png", "class")
    assert doc["tilejson"] == "3.0.0" and doc["tiles"] == ["/t/{z}/{x}/{y}.png"] and doc["scheme"] == "xyz"
    assert (doc["minzoom"], doc["native_zoom"], doc["maxzoom"]) == (0, native, native + 2)
    west, south, east, north = doc["bounds"]
    corners = np.array(like.footprint["coordinates"][0])
    lo, hi = corners.min(axis=0) + 1e-8, corners.max(axis=0) - 1e-8  # (the footprint: to 8 decimals)
    assert west <= lo[0] < hi[0] <= east and south <= lo[1] < hi[1] <= north
    assert east - west < (corners[:, 0].max() - corners[:, 0].min()) * 1.01  # the corners' box, densified


def _clear(v: np.ndarray, margin: float = 0.05) -> np.ndarray:
    """Where a position is at least ``margin`` of a cell from every cell edge (GDAL's transform is approximate)."""
    return np.abs(v - np.round(v)) >= margin


def test_a_class_tile_at_the_native_zoom_is_the_cells_at_its_pixel_centres(cogs):
    like, (path, ids), _, _ = cogs
    z = _native(like)
    centre = _tile_of(like, z, H / 2, W / 2)
    top_right = _tile_of(like, z, 0, W - 1)
    for tx, ty, _, _ in (centre, top_right):
        (got,), valid = map_tiles.read_map_tile(path, z, tx, ty, (1,))
        c, r = _to_raster(like, z, tx, ty, 0.5, 0.5)
        clear = _clear(c) & _clear(r)
        inside = (c >= 0) & (c < W) & (r >= 0) & (r < H)
        want = np.full((256, 256), IGNORE_INDEX, np.uint8)
        want[inside] = ids[r[inside].astype(int), c[inside].astype(int)]
        assert clear.mean() > 0.8
        assert (got[clear & inside] == want[clear & inside]).all()
        assert (valid[clear] == (inside & (want != IGNORE_INDEX))[clear]).all()  # outside, nodata: transparent
    assert not valid.all() and valid.any()  # the corner tile holds some of the raster, not all


@pytest.mark.parametrize("past", [0, 1], ids=["native zoom", "one past"])
def test_a_risk_tile_is_the_worst_of_the_cells_each_pixel_meets(cogs, past):
    like, _, (path, levels), _ = cogs
    z = _native(like) + past
    tx, ty, _, _ = _tile_of(like, z, 300, 400)  # at the nodata corner's corner
    (got,), valid = map_tiles.read_map_tile(path, z, tx, ty, (1,))
    corners = [_to_raster(like, z, tx, ty, dx, dy) for dx in (0, 1) for dy in (0, 1)]
    cs, rs = np.stack([k[0] for k in corners]), np.stack([k[1] for k in corners])
    c0, c1, r0, r1 = (np.floor(cs.min(0)).astype(int), np.floor(cs.max(0)).astype(int),
                      np.floor(rs.min(0)).astype(int), np.floor(rs.max(0)).astype(int))
    one = (c0 == c1) & (r0 == r1) & _clear(cs.min(0)) & _clear(cs.max(0)) & _clear(rs.min(0)) & _clear(rs.max(0))
    assert one.mean() > 0.1 or not past  # at 0.45 of a cell a pixel, a fifth lie in one cell (at 0.9: none)
    assert (got[one] == levels[r0[one], c0[one]]).all()
    cc, rc = _to_raster(like, z, tx, ty, 0.5, 0.5)
    centre = levels[rc.astype(int), cc.astype(int)]
    assert (SEVERITY[got] >= SEVERITY[centre]).all()  # a straddling pixel: the worst of the cells it meets
    for i, j in zip(*np.nonzero(~one)):
        block = levels[max(0, r0[i, j] - 1):r1[i, j] + 2, max(0, c0[i, j] - 1):c1[i, j] + 2]
        assert got[i, j] in block, (i, j)
    assert (valid == (got != IGNORE_INDEX)).all() and valid.any() and not valid.all()


def test_a_one_cell_hazard_is_in_its_tile_at_every_zoom_and_near_where_it_lies(cogs):
    like, _, _, (path, _) = cogs
    top = _native(like) + 2
    cell_m = _cell_m(like)
    for z in range(top + 1):
        reach = max(1.0, cell_m / (2 * HALF / (256 * 2 ** z))) + 1.5  # pixels from a hazard's centre
        tiles = {}
        for value, r, c in HAZARDS:
            tx, ty, px, py = _tile_of(like, z, r + 0.5, c + 0.5)
            if (tx, ty) not in tiles:
                tiles[tx, ty] = map_tiles.read_map_tile(path, z, tx, ty, (1,))[0][0]
            got = tiles[tx, ty][py, px]
            assert SEVERITY[got] >= SEVERITY[value], (z, value, r, c, got)
        for (tx, ty), tile in tiles.items():
            near = [(py, px) for value, r, c in HAZARDS
                    for hx, hy, px, py in [_tile_of(like, z, r + 0.5, c + 0.5)] if (hx, hy) == (tx, ty)]
            for i, j in zip(*np.nonzero(SEVERITY[tile] >= SEVERITY[U + 4])):
                assert min(math.hypot(i - py, j - px) for py, px in near) <= reach, (z, i, j)


def test_tiles_off_the_mosaic_or_its_zooms_are_not_found(cogs):
    like, (path, _), (risk, _), _ = cogs
    top = _native(like) + 2
    tx, ty, _, _ = _tile_of(like, top, H / 2, W / 2)
    assert map_tiles.read_map_tile(path, top, tx, ty, (1,))[1].all()
    for z, x, y in ((top, tx + 200, ty), (top, tx, ty - 200), (top + 1, 2 * tx, 2 * ty), (-1, 0, 0), (3, 8, 0),
                    (3, 0, -1)):
        with pytest.raises(NotFound, match="off the orthomosaic"):
            map_tiles.read_map_tile(path, z, x, y, (1,))
    whole = map_tiles.read_map_tile(risk, 0, 0, 0, (1,))[1]
    assert 0 < whole.sum() <= 4  # the world in one tile: the risk layer's mosaic is a pixel or two


def test_a_low_zoom_reads_a_coarse_overview(cogs, monkeypatch):
    like, _, (path, _), _ = cogs
    with rasterio.open(path) as src:
        factors = src.overviews(1)
    assert factors == [2, 4]
    opened = []
    real_open = rasterio.open

    def spy(p, *args, **kwargs):
        opened.append(kwargs.get("overview_level"))
        return real_open(p, *args, **kwargs)

    monkeypatch.setattr(map_tiles.rasterio, "open", spy)
    native, cell_m = _native(like), _cell_m(like)
    for z in (native + 2, native, native - 1, native - 2, native - 3, 3):
        fits = [i for i, f in enumerate(factors) if cell_m * f <= 2 * HALF / (256 * 2 ** z)]
        level = fits[-1] if fits else None
        assert level == {native + 2: None, native: None, native - 3: 1, 3: 1}.get(z, level)
        opened.clear()
        tx, ty, _, _ = _tile_of(like, z, H / 2, W / 2)
        map_tiles.read_map_tile(path, z, tx, ty, (1,))
        assert opened[-1] == level, (z, opened)
