"""An orthomosaic's risk COG on the flight's risk mosaic (:meth:`app.geo.mosaic.Mosaic.paint_raster`), on a COG the
test writes with :class:`app.geo.raster.CogWriter` (as the ortho job does): it is read at the coarsest of its
levels whose cells are no larger than the grid's, and every grid cell over it is the worst level (uncertain L as
L, below a probable L) of the cells of that level it covers, worked out here cell by cell from the level read by
rasterio; a one-pixel hazard stays on the grid where nearest sampling loses it; photos finer than the grid keep
their hazards the same way."""

from __future__ import annotations

import math

import numpy as np
import pytest
import rasterio
from rasterio.transform import from_origin
from rasterio.windows import Window

from app.geo.mosaic import Mosaic, pixel_affine
from app.geo.raster import CogWriter, RasterGeo, georef_record
from app.risk.decision import UNCERTAIN_BASE as U
from app.risk.severity import SEVERITY
from app.risk.taxonomy import IGNORE_INDEX

CRS, GSD = "EPSG:32633", 0.05
W, H = 1024, 768
X0, Y0 = 390_000.0, 5_820_000.0


def _levels() -> np.ndarray:
    """Level 0 ground with bands of 1 and 2, an uncertain 3 patch, a nodata corner and single hazard pixels."""
    y, x = np.mgrid[:H, :W]
    levels = np.where((x // 37 + y // 53) % 3 == 0, 1, 0).astype(np.uint8)
    levels[(x // 91) % 4 == 3] = 2
    levels[300:340, 500:560] = U + 3
    levels[:H // 5, :W // 5] = IGNORE_INDEX  # outside the mosaic
    for r, c, v in ((401, 613, 5), (77, 901, 4), (650, 133, U + 5), (555, 777, 5)):
        levels[r, c] = v
    return levels


@pytest.fixture(scope="module")
def cog(tmp_path_factory):
    """(the risk COG's path, its georeference record, its full-resolution levels)."""
    path = tmp_path_factory.mktemp("ortho") / "risk.tif"
    transform = tuple(from_origin(X0, Y0, GSD, GSD))[:6]
    geo = RasterGeo(CRS, transform, W, H, GSD, {})
    georef = georef_record(RasterGeo(CRS, transform, W, H, GSD, _footprint(transform)))
    levels = _levels()
    writer = CogWriter(path, geo, IGNORE_INDEX, description="risk level")
    writer.write(Window(0, 0, W, H), levels)
    writer.finish()
    return path, georef, levels


def _footprint(transform) -> dict:
    from app.geo.footprint import WGS84, transformer

    a, _, c, _, e, f = transform
    xs, ys = [c, c + a * W, c + a * W, c, c], [f, f, f + e * H, f + e * H, f]
    lon, lat = transformer(CRS, WGS84).transform(xs, ys)
    return {"type": "Polygon", "coordinates": [[[float(p), float(q)] for p, q in zip(lon, lat)]]}


def _level_read(path, gsd: float, resolution: float) -> tuple[np.ndarray, rasterio.Affine, int]:
    """The coarsest level of the COG with cells no larger than ``resolution`` (rasterio here), its transform and
    factor."""
    with rasterio.open(path) as src:
        fits = [(i, f) for i, f in enumerate(src.overviews(1)) if gsd * f <= resolution * (1 + 1e-9)]
    level, factor = fits[-1] if fits else (None, 1)
    with rasterio.open(path, overview_level=level) if level is not None else rasterio.open(path) as src:
        return src.read(1), src.transform, factor


def _worst_covered(mosaic: Mosaic, values: np.ndarray, transform: rasterio.Affine, eps: float) -> np.ndarray:
    """Each grid cell: the worst value of the source cells it covers (255 where none); ``eps`` > 0 counts only the
    cells it overlaps by an area, ``eps`` < 0 also those that only touch its edge."""
    inv = ~transform
    want = np.full(mosaic.grid.shape, IGNORE_INDEX, np.uint8)
    rank = SEVERITY[values]
    h, w = values.shape
    for r in range(mosaic.height):
        top, bottom = (mosaic.transform @ (0, r))[1], (mosaic.transform @ (0, r + 1))[1]
        v0, v1 = (inv @ (transform.c, top))[1], (inv @ (transform.c, bottom))[1]
        i0, i1 = max(0, math.floor(v0 + eps)), min(h, math.ceil(v1 - eps))
        if i1 <= i0:
            continue
        rows = rank[i0:i1].max(axis=0)
        vals = values[i0:i1][rank[i0:i1].argmax(axis=0), np.arange(w)]  # each column's worst value
        for k in range(mosaic.width):
            left, right = (mosaic.transform @ (k, 0))[0], (mosaic.transform @ (k + 1, 0))[0]
            u0, u1 = (inv @ (left, transform.f))[0], (inv @ (right, transform.f))[0]
            j0, j1 = max(0, math.floor(u0 + eps)), min(w, math.ceil(u1 - eps))
            if j1 > j0 and rows[j0:j1].max() >= 0:
                want[r, k] = vals[j0 + int(rows[j0:j1].argmax())]
    return want


@pytest.mark.parametrize("resolution, factor", [(0.2, 2), (0.1, 2), (0.07, 1), (0.13, 2)])
def test_grid_cells_over_the_ortho_are_the_worst_of_the_level_cells_they_cover(cog, resolution, factor):
    path, georef, _ = cog
    mosaic = Mosaic([georef["footprint_metric"]], [GSD], resolution_m=resolution)
    assert mosaic.crs == CRS
    read = mosaic.paint_raster(path, GSD)
    values, transform, got_factor = _level_read(path, GSD, resolution)
    assert read["factor"] == got_factor == factor and read["cell_m"] == pytest.approx(GSD * factor)
    overlapped = _worst_covered(mosaic, values, transform, 1e-6)
    touched = _worst_covered(mosaic, values, transform, -1e-6)
    # a grid edge that falls on a source cell's edge (0.07 m against 0.05 m: every 0.35 m) takes the cell beyond it
    # too (GDAL's boundary in floating point): the worse, never the better
    same = (mosaic.grid == overlapped) | (mosaic.grid == touched)
    assert same.all(), f"{(~same).sum()} cells are neither"
    assert (mosaic.grid == overlapped).mean() > 0.99
    present = {int(v) for v in np.unique(values) if v != IGNORE_INDEX}
    assert present <= {int(v) for v in np.unique(mosaic.grid)}, "every value of the level read is on the grid"


def test_a_one_pixel_hazard_stays_where_nearest_loses_it(cog):
    path, georef, levels = cog
    mosaic = Mosaic([georef["footprint_metric"]], [GSD], resolution_m=0.07)  # reads the raster itself
    mosaic.paint_raster(path, GSD)
    (x, y), = [from_origin(X0, Y0, GSD, GSD) @ (613 + 0.5, 401 + 0.5)]
    c, r = ~mosaic.transform @ (x, y)
    assert mosaic.grid[int(r), int(c)] == 5
    assert (mosaic.grid == 5).sum() >= 2 and (mosaic.grid == U + 5).sum() >= 1 and (mosaic.grid == 4).sum() >= 1
    nearest = np.full_like(mosaic.grid, IGNORE_INDEX)
    rasterio.warp.reproject(levels, nearest, src_transform=from_origin(X0, Y0, GSD, GSD), src_crs=CRS,
                            src_nodata=IGNORE_INDEX, dst_transform=mosaic.transform, dst_crs=CRS,
                            dst_nodata=IGNORE_INDEX, resampling=rasterio.enums.Resampling.nearest)
    assert (nearest == 5).sum() < (mosaic.grid == 5).sum(), "nearest sampling drops a one-pixel hazard"


def test_a_photo_finer_than_the_grid_keeps_its_hazards_and_one_as_fine_is_nearest(cog):
    _, georef, levels = cog
    footprint = georef["footprint_metric"]
    coarse = Mosaic([footprint], [GSD], resolution_m=0.2)
    coarse.paint(levels, footprint)
    assert (coarse.grid == 5).sum() == 2 and (coarse.grid == 4).sum() == 1 and (coarse.grid == U + 5).sum() == 1
    # the 40 x 60 px patch, 2 x 3 m: 10 x 15 cells of 0.2 m, and a row or column more where its edge falls on
    # a cell's edge (GDAL takes the cell beyond it too)
    assert 10 * 15 <= (coarse.grid == U + 3).sum() <= 11 * 16
    same = Mosaic([footprint], [GSD])
    same.paint(levels, footprint)
    r0, c0 = round((same.top - Y0) / GSD), round((X0 - same.left) / GSD)  # the bounds snapped out to whole cells
    assert same.resolution_m == GSD and (same.grid[r0:r0 + H, c0:c0 + W] == levels).all()
    assert pixel_affine(footprint, W, H).a == pytest.approx(GSD)


def test_the_written_mosaic_keeps_every_hazard_in_its_overviews(cog, tmp_path):
    _, georef, levels = cog
    footprint = georef["footprint_metric"]
    mosaic = Mosaic([footprint], [GSD])
    mosaic.paint(levels, footprint)
    out = tmp_path / "flight.tif"
    mosaic.write(out)
    with rasterio.open(out) as src:
        factors = src.overviews(1)
        assert factors
    for level in range(len(factors)):
        with rasterio.open(out, overview_level=level) as ov:
            values = ov.read(1)
        # the two single level-5 pixels, the level-4 one and the uncertain 5 survive every halving
        assert (values == 5).any() and (values == 4).any() and (values == U + 5).any(), f"overview {level}"
