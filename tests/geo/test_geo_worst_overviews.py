"""A risk COG's overviews, tiles and views keep the worst level (app/geo/raster.py ``CogWriter(overview_ranks=)``,
app/geo/tiles.py, app/geo/overviews.py): single-pixel level-5 and uncertain-4 cells among zeros are in every
overview level, every zoomed-out tile and the small view, at even and odd sizes and across strips; a nodata area
stays nodata and never wins over a level; the class COG keeps its nearest overviews. Each expectation is computed
here a second way (the maximum of the :data:`SEVERITY` ranks over each full-resolution block, mapped back with
:data:`VALUE_BY_RANK`), not with the code under test."""

from __future__ import annotations

import math

import numpy as np
import pytest
import rasterio
from rasterio.windows import Window
from rio_cogeo.cogeo import cog_validate

import app.geo.raster as raster
from app.cli import main
from app.geo.mosaic import risk_colormap
from app.geo.overviews import read_level
from app.geo.raster import WORST_OVERVIEWS, CogWriter, gdal_env, read_georeference
from app.geo.tiles import TILE, max_zoom, read_tile, tile_window
from app.risk.decision import UNCERTAIN_BASE
from app.risk.severity import SEVERITY, VALUE_BY_RANK, worst_halve, worst_pool, worst_reduce
from app.risk.taxonomy import IGNORE_INDEX
from tests.geo.test_geo_orthomosaic import write_ortho

U = UNCERTAIN_BASE


def block_worst(full: np.ndarray, factor: int) -> np.ndarray:
    """The worst value of each ``factor`` x ``factor`` block of ``full`` (the last ones cut at the edge)."""
    h, w = full.shape
    hh, ww = math.ceil(h / factor) * factor, math.ceil(w / factor) * factor
    rank = np.full((hh, ww), -1, np.int16)
    rank[:h, :w] = SEVERITY[full]
    rank = rank.reshape(hh // factor, factor, ww // factor, factor).max(axis=(1, 3))
    return VALUE_BY_RANK[rank + 1]


def hazard_map(width: int, height: int) -> tuple[np.ndarray, list[tuple[int, int, int]]]:
    """Zeros with a nodata corner, a probable 3 beside an uncertain 3, and single-pixel level-5 and uncertain-4
    cells (at the last row and column too, where an odd size cuts a block); returns the map and its hazards."""
    full = np.zeros((height, width), np.uint8)
    full[:300, :400] = IGNORE_INDEX
    hazards = [(5, 301, 430), (U + 4, 299, 401), (5, height - 1, width - 1), (U + 4, height - 1, 3),
               (5, 7, width - 1), (U + 4, height // 2 + 1, width // 2 + 1), (5, 150, 150)]  # the last one: nodata
    for value, r, c in hazards:
        full[r, c] = value
    full[900, 900], full[900, 901] = U + 3, 3
    return full, hazards


def write_risk(path, like, full: np.ndarray, ranks=SEVERITY) -> None:
    with gdal_env():
        writer = CogWriter(path, like, IGNORE_INDEX, risk_colormap(), "risk level", overview_ranks=ranks)
        writer.write(Window(0, 0, like.width, like.height), full)
        writer.finish()


def test_worst_halve_keeps_the_worst_of_each_pair_of_rows_and_columns():
    values = np.array([[0, 1, U + 4, 3, 2],
                       [2, 0, 4, 255, 255],
                       [255, 255, U + 5, U + 3, 1]], np.uint8)
    assert worst_halve(values, SEVERITY).tolist() == [[2, 4, 2], [IGNORE_INDEX, U + 5, 1]]
    assert worst_halve(np.array([[U + 3, 3]], np.uint8), SEVERITY).tolist() == [[3]]  # probable over uncertain
    assert worst_reduce(values, SEVERITY, 4).tolist() == [[U + 5, 2]]
    assert (worst_reduce(values, SEVERITY, 1) == values).all()
    with pytest.raises(ValueError, match="power of two"):
        worst_reduce(values, SEVERITY, 3)


@pytest.mark.parametrize(("width", "height", "strip_cells"), [(2600, 2200, None), (2601, 1875, None),
                                                               (2601, 1875, 40_000)],
                         ids=["even", "odd", "odd in narrow strips"])
def test_every_risk_overview_holds_the_worst_level_of_its_cells(tmp_path, monkeypatch, width, height, strip_cells):
    if strip_cells:
        monkeypatch.setattr(raster, "STRIP_CELLS", strip_cells)  # many strips, a strip's rows odd
    like = read_georeference(write_ortho(tmp_path / "like.tif", width, height, alpha=False))
    full, hazards = hazard_map(width, height)
    write_risk(tmp_path / "risk.tif", like, full)
    valid, errors, _ = cog_validate(tmp_path / "risk.tif", quiet=True)
    assert valid, errors
    with rasterio.open(tmp_path / "risk.tif") as cog:
        assert cog.tags()["OVERVIEW_RESAMPLING"] == WORST_OVERVIEWS
        np.testing.assert_array_equal(cog.read(1), full)  # the map itself is what was written
        factors = cog.overviews(1)
    assert len(factors) >= 2 and factors == [2 ** j for j in range(1, len(factors) + 1)]
    for level, factor in enumerate(factors):
        with rasterio.open(tmp_path / "risk.tif", overview_level=level) as ov:
            got = ov.read(1)
        assert got.shape == (math.ceil(height / factor), math.ceil(width / factor))
        np.testing.assert_array_equal(got, block_worst(full, factor))
        for value, r, c in hazards[:-1]:
            assert got[r // factor, c // factor] == value, (factor, value, r, c)
        assert got[150 // factor, 150 // factor] == 5  # a level in a nodata block wins over it
        assert (got[:300 // factor - 1, :100 // factor] == IGNORE_INDEX).all()  # nodata stays nodata
        assert got[900 // factor, 900 // factor] == 3  # a probable 3 over an uncertain 3


def test_class_overviews_stay_nearest(tmp_path):
    like = read_georeference(write_ortho(tmp_path / "like.tif", 2600, 2200, alpha=False))
    full, hazards = hazard_map(2600, 2200)
    with gdal_env():
        writer = CogWriter(tmp_path / "class.tif", like, IGNORE_INDEX, description="SDD class id")
        writer.write(Window(0, 0, like.width, like.height), full)
        writer.finish()
    with rasterio.open(tmp_path / "class.tif") as cog:
        assert cog.tags()["OVERVIEW_RESAMPLING"] == "NEAREST"
        np.testing.assert_array_equal(cog.read(1), full)
    with rasterio.open(tmp_path / "class.tif", overview_level=1) as ov:
        got = ov.read(1)
    assert np.isin(got, [0, IGNORE_INDEX]).mean() > 0.999  # ids sampled: single pixels are (mostly) not there
    assert not all(got[r // 4, c // 4] == v for v, r, c in hazards)


@pytest.mark.parametrize(("width", "height"), [(2600, 2200), (2601, 1875)], ids=["even", "odd"])
def test_every_zoomed_out_tile_holds_the_worst_level_of_its_cells(tmp_path, width, height):
    like = read_georeference(write_ortho(tmp_path / "like.tif", width, height, alpha=False))
    full, hazards = hazard_map(width, height)
    write_risk(tmp_path / "risk.tif", like, full)
    top = max_zoom(width, height)
    with rasterio.open(tmp_path / "risk.tif") as cog:
        assert top == 4 and cog.overviews(1)[-1] < 16  # zoom 0 is reduced from the coarsest overview
    for z in range(top + 1):
        factor = 2 ** (top - z)
        want = block_worst(full, factor)
        seen = block_worst(np.where(full == IGNORE_INDEX, 0, 1).astype(np.uint8), factor) == 1
        for ty in range(math.ceil(height / (TILE * factor))):
            for tx in range(math.ceil(width / (TILE * factor))):
                where = tile_window(width, height, z, tx, ty)
                (values,), valid = read_tile(tmp_path / "risk.tif", where, (1,))
                oh, ow = where.out
                rows, cols = slice(ty * TILE, ty * TILE + oh), slice(tx * TILE, tx * TILE + ow)
                np.testing.assert_array_equal(values[:oh, :ow], want[rows, cols])
                np.testing.assert_array_equal(valid[:oh, :ow], seen[rows, cols])
                assert not valid[oh:].any() and not valid[:, ow:].any()
        for value, r, c in hazards:
            tile_of = tile_window(width, height, z, c // (TILE * factor), r // (TILE * factor))
            (values,), _ = read_tile(tmp_path / "risk.tif", tile_of, (1,))
            assert values[(r // factor) % TILE, (c // factor) % TILE] == value, (z, value, r, c)


def test_the_small_view_holds_every_hazard(tmp_path):
    like = read_georeference(write_ortho(tmp_path / "like.tif", 2601, 1875, alpha=False))
    full, hazards = hazard_map(2601, 1875)
    write_risk(tmp_path / "risk.tif", like, full)
    (values,), _ = read_level(tmp_path / "risk.tif", 256, 185, (1,))
    view = worst_pool(values, 185, 256)
    rows, cols = np.arange(185) * values.shape[0] // 185, np.arange(256) * values.shape[1] // 256
    for value, r, c in hazards:
        i, j = np.searchsorted(rows, r // 4, "right") - 1, np.searchsorted(cols, c // 4, "right") - 1
        assert view[i, j] == value, (value, r, c)


def test_an_orthomosaic_run_writes_worst_risk_and_nearest_class_overviews(tmp_path, tiny_model, monkeypatch):
    monkeypatch.setenv("GROUNDRISK_MODEL", str(tiny_model))
    src = write_ortho(tmp_path / "site.tif", 1100, 1040)
    assert main(["predict", str(src), "--out", str(tmp_path / "out"), "--threads", "1", "--window-px", "512"]) == 0
    with rasterio.open(tmp_path / "out" / "site.risk.tif") as risk, \
            rasterio.open(tmp_path / "out" / "site.class.tif") as ids:
        assert risk.tags()["OVERVIEW_RESAMPLING"] == WORST_OVERVIEWS and ids.tags()["OVERVIEW_RESAMPLING"] == "NEAREST"
        full, factors = risk.read(1), risk.overviews(1)
    assert factors and len(np.unique(full)) > 3  # a map of several levels, and overviews of it
    for level, factor in enumerate(factors):
        with rasterio.open(tmp_path / "out" / "site.risk.tif", overview_level=level) as ov:
            np.testing.assert_array_equal(ov.read(1), block_worst(full, factor))
