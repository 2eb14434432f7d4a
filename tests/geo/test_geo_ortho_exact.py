"""The orthomosaic's faster paths write the outputs of the plain ones, to the bit.

Each window (:func:`app.geo.orthomosaic.assess_window`) gives the class ids, risk levels, confidence, counts,
expected people, landing zones and probable objects that the photo pipeline gives on its read window
(:func:`app.prediction.assess`, masked, then the zone search and :func:`app.geo.objects.assessed_objects`: how a
window was computed before), on a raster with an alpha band and on one without (every pixel inside: no mask read);
:class:`app.geo.raster.CogWriter` writes, byte for byte, the file that :func:`rio_cogeo.cogeo.cog_translate` makes of
a DEFLATE temporary (pixels, overviews, tags, palette, layout); a risk layer's (``overview_ranks``) differs from it
by design in its overviews alone (the worst level of the cells they cover: tests/geo/test_geo_worst_overviews.py),
and in its ``OVERVIEW_RESAMPLING`` tag.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import rasterio
from rasterio.windows import Window
from rio_cogeo.cogeo import cog_translate, cog_validate
from rio_cogeo.profiles import cog_profiles

from app.geo.mosaic import risk_colormap
from app.geo.objects import assessed_objects
from app.geo.orthomosaic import assess_window, margin_px
from app.geo.raster import (
    BLOCK,
    GDAL_CACHE_MB,
    ZLEVEL,
    CogWriter,
    gdal_env,
    georeference_of,
    read_georeference,
    windows,
)
from app.ml.segmenter import Segmenter
from app.prediction import assess, landing_zones
from app.risk.buffers import DEFAULT as DEFAULT_BUFFERS
from app.risk.decision import default_rule
from app.risk.density import expected_people
from app.risk.render import quantize_confidence
from app.risk.scale import GroundScale
from app.risk.severity import SEVERITY
from app.risk.tables import default_table
from app.risk.taxonomy import IGNORE_INDEX, PERSON_CLASS_ID
from app.risk.zone_params import ZoneParams
from tests.geo.test_geo_orthomosaic import write_ortho
from tests.geo.test_geo_worst_overviews import block_worst


def _plain_window(src, core: Window, read: Window, segmenter, table, rule, buffers, zone_params) -> dict:
    """One window the plain way: the photo pipeline on the read window, masked, kept on the core."""
    gsd_m = georeference_of(src).gsd_m
    scale = GroundScale(gsd_m, "geotransform")
    bands = (1, 2, 3) if src.count >= 3 else (1, 1, 1)
    rgb = np.ascontiguousarray(src.read(bands, window=read).transpose(1, 2, 0))
    valid = src.dataset_mask(window=read) > 0
    result = assess(rgb, segmenter, table, scale, rule, buffers)
    result.risk[~valid] = IGNORE_INDEX
    result.class_ids[~valid] = IGNORE_INDEX
    result.confidence[~valid] = 0.0
    ys = slice(core.row_off - read.row_off, core.row_off - read.row_off + core.height)
    xs = slice(core.col_off - read.col_off, core.col_off - read.col_off + core.width)
    zones = [z | {"x": z["x"] + read.col_off, "y": z["y"] + read.row_off}
             for z in landing_zones(result, zone_params, scale)["landing_zones"]
             if ys.start <= z["y"] < ys.stop and xs.start <= z["x"] < xs.stop]
    ph, pw = result.probs.shape[1:]
    seen = cv2.resize(valid.astype(np.float32), (pw, ph), interpolation=cv2.INTER_AREA)
    h, w = valid.shape
    r0, r1, c0, c1 = (round(ys.start * ph / h), round(ys.stop * ph / h), round(xs.start * pw / w),
                      round(xs.stop * pw / w))
    got = expected_people((result.probs[PERSON_CLASS_ID] * seen)[r0:r1, c0:c1], (core.height, core.width), gsd_m)
    objects = assessed_objects(result.class_ids, result.tails, result.probs, table, rule, gsd_m,
                               result.domain.in_domain, seen)
    x0, y0 = core.col_off - read.col_off, core.row_off - read.row_off
    objects = [o | {"x": round(o["x"] + read.col_off, 2), "y": round(o["y"] + read.row_off, 2)} for o in objects
               if x0 <= o["x"] < x0 + core.width and y0 <= o["y"] < y0 + core.height]
    risk = result.risk[ys, xs]
    return {"ids": result.class_ids[ys, xs], "risk": risk, "confidence": result.confidence[ys, xs],
            "people": np.array([got.expected, got.low, got.high]), "zones": zones, "objects": objects}


@pytest.mark.parametrize("alpha", [True, False], ids=["alpha band", "rgb only"])
def test_every_window_is_the_photo_pipelines_to_the_bit(tmp_path, tiny_model, alpha):
    src_path = write_ortho(tmp_path / "site.tif", 700, 520, alpha=alpha)
    segmenter = Segmenter.from_path(tiny_model, threads=1)
    # zones on every level below people, no buffers: the tiny model leaves room for some in each window
    table, rule, zone_params = default_table(), default_rule(), ZoneParams(radius_m=1.0, max_level=5, buffers_m={})
    geo = read_georeference(src_path)
    pairs = list(windows(geo.width, geo.height, 384, margin_px(DEFAULT_BUFFERS, geo.gsd_m)))
    objects = zones = unknown = 0
    with gdal_env(), rasterio.open(src_path) as src:
        for n, (core, read) in enumerate(pairs):
            fast = assess_window(src, n, core, read, segmenter, table, rule, DEFAULT_BUFFERS, zone_params)
            plain = _plain_window(src, core, read, segmenter, table, rule, DEFAULT_BUFFERS, zone_params)
            np.testing.assert_array_equal(fast.ids, plain["ids"])
            np.testing.assert_array_equal(fast.risk, plain["risk"])
            np.testing.assert_array_equal(fast.confidence, quantize_confidence(plain["confidence"]))
            np.testing.assert_array_equal(fast.counts, np.bincount(plain["risk"].ravel(), minlength=256))
            np.testing.assert_array_equal(fast.class_counts, np.bincount(plain["ids"].ravel(), minlength=256))
            np.testing.assert_array_equal(fast.people, plain["people"])  # the same floats, not close ones
            assert fast.zones == plain["zones"] and fast.objects == plain["objects"]
            objects, zones = objects + len(fast.objects), zones + len(fast.zones)
            unknown += int((fast.ids == IGNORE_INDEX).sum())
            assert fast.ids.flags.c_contiguous and fast.ids.shape == (core.height, core.width)
    assert objects > 0 and zones > 0, "the comparison covers objects and zones"
    assert (unknown > 0) == alpha, "the alpha band's corner is outside the mosaic; without one nothing is"


def _old_cog(path, like, nodata, colormap, description, arrays: dict) -> None:
    """The COG the way CogWriter wrote it before: a DEFLATE temporary, then rio-cogeo's cog_translate."""
    tmp = path.with_name(path.name + ".old.tif")
    with rasterio.open(tmp, "w", driver="GTiff", width=like.width, height=like.height, count=1, dtype="uint8",
                       crs=like.crs, transform=rasterio.Affine(*like.transform), nodata=nodata, tiled=True,
                       blockxsize=BLOCK, blockysize=BLOCK, compress="deflate", zlevel=ZLEVEL) as dst:
        dst.set_band_description(1, description)
        for window, array in arrays.items():
            dst.write(array, 1, window=window)
        if colormap:
            dst.write_colormap(1, colormap)
    cog_translate(tmp, path, dict(cog_profiles.get("deflate"), zlevel=ZLEVEL), overview_resampling="nearest",
                  quiet=True, in_memory=False, config={"GDAL_CACHEMAX": GDAL_CACHE_MB, "GDAL_NUM_THREADS": 1})
    tmp.unlink()


@pytest.mark.parametrize("layer", ["risk", "confidence"])
def test_cog_writer_writes_cog_translates_file_byte_for_byte_but_risk_overviews(tmp_path, layer):
    like = read_georeference(write_ortho(tmp_path / "like.tif", 1300, 1100, alpha=False))
    rng = np.random.default_rng(7)
    y, x = np.mgrid[0:like.height, 0:like.width]
    full = ((x // 37 + y // 23) % 6).astype(np.uint8) if layer == "risk" else \
        rng.integers(0, 256, (like.height, like.width), dtype=np.uint8)
    full[:90, :130] = IGNORE_INDEX if layer == "risk" else 0
    nodata, colormap = (IGNORE_INDEX, risk_colormap()) if layer == "risk" else (None, None)
    cores = {core: np.ascontiguousarray(full[core.row_off:core.row_off + core.height,
                                             core.col_off:core.col_off + core.width])
             for core, _ in windows(like.width, like.height, 600, 50)}
    new, old = tmp_path / "new.tif", tmp_path / "old.tif"
    ranks = SEVERITY if layer == "risk" else None  # as the orthomosaic writes them
    with gdal_env():
        writer = CogWriter(new, like, nodata, colormap, layer, overview_ranks=ranks)
        for window in reversed(list(cores)):  # windows come back in any order
            writer.write(window, cores[window])
        writer.finish()
        _old_cog(old, like, nodata, colormap, layer, cores)
    if ranks is None:
        assert new.read_bytes() == old.read_bytes()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["like.tif", "new.tif", "old.tif"], "no temporary left"
    valid, errors, _ = cog_validate(new, quiet=True)
    assert valid, errors
    with rasterio.open(new) as cog, rasterio.open(old) as was:
        np.testing.assert_array_equal(cog.read(1), full)
        np.testing.assert_array_equal(was.read(1), full)  # the full-resolution pixels are the old ones
        assert cog.overviews(1) == [2, 4] and cog.block_shapes == [(BLOCK, BLOCK)]
        assert (cog.profile, cog.descriptions) == (was.profile, was.descriptions)
        if ranks is not None:
            assert cog.colormap(1) == was.colormap(1)
            assert cog.tags() == was.tags() | {"OVERVIEW_RESAMPLING": "WORST_SEVERITY"}
    if ranks is not None:  # the risk layer's overviews: the worst level of their cells, not the nearest one
        for level, factor in enumerate([2, 4]):
            with rasterio.open(new, overview_level=level) as ov, rasterio.open(old, overview_level=level) as nearest:
                np.testing.assert_array_equal(ov.read(1), block_worst(full, factor))
                assert (ov.read(1) != nearest.read(1)).any()


def test_an_aborted_cog_writer_leaves_nothing(tmp_path):
    like = read_georeference(write_ortho(tmp_path / "like.tif", 300, 200, alpha=False))
    with gdal_env():
        writer = CogWriter(tmp_path / "x.tif", like)
        writer.write(Window(0, 0, 300, 200), np.zeros((200, 300), np.uint8))
        writer.abort()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["like.tif"]
