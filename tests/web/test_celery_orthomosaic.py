"""GROUNDRISK_QUEUE=celery fans an orthomosaic's windows out (issue 37 item 6): ``groundrisk predict ORTHO.tif``
sends one Celery task per window to two real ``groundrisk worker`` processes on a real redis-server, merges what
they write into its COGs, and the outputs are the single process's: the same pixels in every COG, the same
georeference, the same summary and GeoJSON; both workers took windows and no window folder is left. Without a
worker the run fails at once, saying so."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import rasterio
from rio_cogeo.cogeo import cog_validate

from app.cli import main
from app.cli.common import EXIT_INPUT_ERROR
from tests.geo.test_geo_orthomosaic import write_ortho
from tests.web.test_celery import redis_url, stack  # noqa: F401 (fixtures)

pytestmark = pytest.mark.celery

OUTPUTS = ("class", "risk", "confidence")


def predict(out: Path, src: Path, model: Path) -> int:
    return main(["predict", str(src), "--out", str(out), "--model", str(model), "--threads", "1",
                 "--window-px", "256", "--zone-radius-m", "1.5"])


def raster(path: Path) -> tuple[np.ndarray, tuple]:
    """The band and its georeference, nodata and (the risk COG) palette."""
    with rasterio.open(path) as r:
        colours = r.colormap(1) if path.name.endswith(".risk.tif") else None
        return r.read(1), (r.crs, r.transform, r.width, r.height, r.nodata, colours)


def summary(out: Path) -> dict:
    info = json.loads((out / "site.json").read_text())
    return {k: v for k, v in info.items() if k not in ("timings_ms", "workers")}


def test_windows_fan_out_to_two_workers_and_merge_into_the_single_process_output(stack, settings, tmp_path,  # noqa: F811
                                                                                 monkeypatch):
    src = write_ortho(tmp_path / "site.tif", 700, 520)  # 3 x 3 windows of 256 px
    monkeypatch.delenv("GROUNDRISK_QUEUE", raising=False)
    assert predict(tmp_path / "one", src, settings.model) == 0
    stack.worker()
    stack.worker()
    monkeypatch.setenv("GROUNDRISK_QUEUE", "celery")
    monkeypatch.setenv("GROUNDRISK_BROKER_URL", stack.broker_url)
    assert predict(tmp_path / "fan", src, settings.model) == 0

    for name in OUTPUTS:
        one, fan = tmp_path / "one" / f"site.{name}.tif", tmp_path / "fan" / f"site.{name}.tif"
        assert cog_validate(fan, quiet=True)[0]
        (a, meta_a), (b, meta_b) = raster(one), raster(fan)
        assert meta_a == meta_b
        assert np.array_equal(a, b), f"{name}: {int((a != b).sum())} pixels differ"
    assert summary(tmp_path / "one") == summary(tmp_path / "fan")
    assert (tmp_path / "one" / "site.geojson").read_bytes() == (tmp_path / "fan" / "site.geojson").read_bytes()
    info = json.loads((tmp_path / "fan" / "site.json").read_text())
    assert info["windows"] == 9 and sum(info["workers"].values()) == 9
    assert len(info["workers"]) == 2, info["workers"]  # both workers took windows
    assert json.loads((tmp_path / "one" / "site.json").read_text())["workers"] == {"this process": 9}
    assert [p.name for p in (tmp_path / "fan").iterdir() if p.name.startswith(".")] == []


def test_without_a_worker_the_fan_out_fails_at_once_and_says_so(settings, redis_url, tmp_path, monkeypatch,  # noqa: F811
                                                                capsys):
    src = write_ortho(tmp_path / "site.tif", 300, 260)
    monkeypatch.setenv("GROUNDRISK_QUEUE", "celery")
    monkeypatch.setenv("GROUNDRISK_BROKER_URL", f"{redis_url}/15")
    assert predict(tmp_path / "out", src, settings.model) == EXIT_INPUT_ERROR
    said = capsys.readouterr()
    assert "no groundrisk worker answers" in said.out + said.err
    assert not (tmp_path / "out" / "site.class.tif").exists()
    assert [p.name for p in (tmp_path / "out").iterdir()] == []
