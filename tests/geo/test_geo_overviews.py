"""app/geo/overviews.py on crafted arrays and a written COG: the worst level of each block wins (a probable L over
an uncertain L, a higher level over both, nodata only where a block holds nothing), blocks partition the map at
any factor, and a view reads the smallest overview at least its size (the raster only when none is)."""

from __future__ import annotations

import numpy as np
import pytest
from rasterio.windows import Window

from app.geo.mosaic import risk_colormap
from app.geo.overviews import read_level
from app.geo.raster import CogWriter, gdal_env, read_georeference
from app.risk.decision import UNCERTAIN_BASE
from app.risk.severity import worst_pool
from app.risk.taxonomy import IGNORE_INDEX
from tests.geo.test_geo_orthomosaic import write_ortho

U = UNCERTAIN_BASE


def test_the_worst_level_of_each_block_wins():
    levels = np.array([[0, 1, U + 4, 3],
                       [2, 0, 4, 255],
                       [255, 255, U + 5, U + 3],
                       [255, 255, 1, 2]], np.uint8)
    assert worst_pool(levels, 2, 2).tolist() == [[2, 4], [IGNORE_INDEX, U + 5]]
    assert worst_pool(levels, 1, 1).tolist() == [[U + 5]]  # uncertain 5 is treated as 5: above a probable 4
    assert worst_pool(np.array([[U + 3, 3]], np.uint8), 1, 1).tolist() == [[3]]  # probable 3 over uncertain 3
    assert (worst_pool(levels, 4, 4) == levels).all()


def test_blocks_partition_the_map_at_a_factor_that_does_not_divide():
    levels = np.zeros((7, 10), np.uint8)
    levels[6, 9] = 5  # the last row and column still belong to a block
    levels[0, 0] = 4
    out = worst_pool(levels, 3, 4)
    assert out.shape == (3, 4) and out[2, 3] == 5 and out[0, 0] == 4 and (out[1] == 0).all()
    with pytest.raises(ValueError, match="cannot be pooled up"):
        worst_pool(levels, 8, 10)


def test_a_view_reads_the_smallest_overview_at_least_its_size(tmp_path):
    src = write_ortho(tmp_path / "o.tif", 3000, 2000)
    geo = read_georeference(src)
    values = np.random.default_rng(0).integers(0, 6, (2000, 3000)).astype(np.uint8)
    values[:400, :600] = IGNORE_INDEX
    with gdal_env():
        writer = CogWriter(tmp_path / "risk.tif", geo, IGNORE_INDEX, risk_colormap())
        writer.write(Window(0, 0, 3000, 2000), values)
        writer.finish()
    (small,), valid = read_level(tmp_path / "risk.tif", 256, 171, (1,))
    assert small.shape == valid.shape == (500, 750)  # overviews 1/2 and 1/4: the 1/4 one is large enough
    assert not valid[:100, :150].any() and valid[100:, 150:].all()
    (mid,), _ = read_level(tmp_path / "risk.tif", 1024, 683, (1,))
    assert mid.shape == (1000, 1500)
    (whole,), _ = read_level(tmp_path / "risk.tif", 2048, 1365, (1,))
    assert (whole == values).all()  # no overview is that large: the raster itself
