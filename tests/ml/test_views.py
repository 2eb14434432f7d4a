"""Test-time views (app.ml.views): each view's logits map back onto the original grid, and averaging a view
set makes any network equivariant under that set's symmetries."""

from __future__ import annotations

import numpy as np
import pytest

from app.config import Settings, SettingsError
from app.ml.segmenter import Segmenter
from app.ml.views import VIEW_NAMES, averaged_logits, view_count
from tests.ml.test_segmenter import _smooth_image


def _pooling_net(mix: np.ndarray):
    """A network that commutes with flips and transposes: 4x4 mean pooling, then a per-cell channel mix."""
    def run(batch: np.ndarray) -> np.ndarray:
        _, c, h, w = batch.shape
        pooled = batch[0].reshape(c, h // 4, 4, w // 4, 4).mean(axis=(2, 4))
        return np.einsum("kc,chw->khw", mix, pooled).astype(np.float32)
    return run


def test_view_counts():
    assert [view_count(v) for v in VIEW_NAMES] == [1, 4, 8]
    with pytest.raises(ValueError, match="unknown test-time views 'd16'; choose one of none, flips, d8"):
        view_count("d16")


@pytest.mark.parametrize("views", VIEW_NAMES)
def test_every_view_maps_back_onto_the_original_grid(views):
    # For a network that commutes with the symmetries every view gives the same logits once mapped back, so the
    # average equals one plain pass; a wrong inverse (e.g. transposing before undoing the flips) would not.
    rng = np.random.default_rng(0)
    chw = rng.normal(size=(3, 64, 96)).astype(np.float32)  # not square: a transpose changes the shape
    run = _pooling_net(rng.normal(size=(5, 3)))
    np.testing.assert_allclose(averaged_logits(run, chw, views), run(chw[None]), rtol=1e-5, atol=1e-5)


def test_averaging_makes_the_real_model_equivariant(tiny_model):
    # The tiny model's random 4x4 kernels do not commute with flips; the average over a view set does, exactly
    # for an input that needs no padding (256x192 fills the tiny model's working box: no resize either).
    img = _smooth_image(256, 192, seed=5)
    flipped, transposed = np.ascontiguousarray(img[:, ::-1]), np.ascontiguousarray(img.transpose(1, 0, 2))
    plain = Segmenter.from_path(tiny_model, threads=1, policy="downscale")
    assert not np.allclose(plain.logits(flipped), plain.logits(img)[:, :, ::-1], atol=1e-3)
    flips = Segmenter.from_path(tiny_model, threads=1, policy="downscale", views="flips")
    np.testing.assert_allclose(flips.logits(flipped), flips.logits(img)[:, :, ::-1], rtol=1e-5, atol=1e-5)
    assert not np.allclose(flips.logits(transposed), flips.logits(img).transpose(0, 2, 1), atol=1e-3)
    d8 = Segmenter.from_path(tiny_model, threads=1, policy="downscale", views="d8")
    np.testing.assert_allclose(d8.logits(transposed), d8.logits(img).transpose(0, 2, 1), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(d8.logits(flipped), d8.logits(img)[:, :, ::-1], rtol=1e-5, atol=1e-5)


def test_tiles_run_in_views_too(tiny_model):
    img = _smooth_image(600, 400, seed=7)
    plain = Segmenter.from_path(tiny_model, threads=1, policy="tile", tile_scale=1.0)
    d8 = Segmenter.from_path(tiny_model, threads=1, policy="tile", tile_scale=1.0, views="d8")
    a, b = plain.predict(img), d8.predict(img)
    assert a.class_ids.shape == b.class_ids.shape == (400, 600)
    assert b.plan.tiles == a.plan.tiles > 1 and not np.array_equal(plain.logits(img), d8.logits(img))


def test_the_plan_records_the_views(tiny_model):
    seg = Segmenter.from_path(tiny_model, threads=1, views="flips")
    plan = seg.predict(_smooth_image(300, 200, seed=1)).plan
    assert plan.views == "flips" and plan.to_dict()["views"] == "flips"
    assert "1 tile x 4 views (flips)" in plan.summary()
    assert "views" not in Segmenter.from_path(tiny_model, threads=1).plan(300, 200).summary()


def test_unknown_views_are_refused_at_load(tiny_model):
    with pytest.raises(ValueError, match="unknown test-time views 'all'"):
        Segmenter.from_path(tiny_model, views="all")
    with pytest.raises(SettingsError, match="GROUNDRISK_VIEWS"):
        Settings.from_env(env={"GROUNDRISK_VIEWS": "all"})
    assert Settings.from_env(env={"GROUNDRISK_VIEWS": "d8"}).views == "d8"
