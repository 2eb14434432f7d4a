"""Smoke test of bench/encoders.py (issue 34): two real ONNX models (the tiny test model and a copy of it with its
card) time through ONNX Runtime on a val image; the JSON (led by its command) holds both, the baseline's CPU ratio
is exactly 1 in every round and the copy's is a positive figure; two files of one name are refused."""

from __future__ import annotations

import json
import shutil

import pytest

from app.ml.model_card import card_path_for
from bench import encoders
from tests.conftest import SDD, need_shared


def test_encoders_bench_times_each_model_against_the_first(tiny_model, tmp_path):
    image = need_shared(SDD) / "images" / "000.jpg"
    (tmp_path / "b").mkdir()
    other = tmp_path / "b" / "other.onnx"
    shutil.copy(tiny_model, other)
    shutil.copy(card_path_for(tiny_model), card_path_for(other))
    out = tmp_path / "enc.json"
    assert encoders.main([str(tiny_model), str(other), "--image", str(image), "--threads", "1", "--rounds", "2",
                          "--repeats", "1", "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    assert data["command"].startswith("python bench/encoders.py") and data["cpu"]
    assert list(data["models"]) == ["tiny", "other"]
    for size in ("768x512", "1500x1000"):
        base = data["models"]["tiny"]["sizes"][size]
        assert base["cpu_vs_baseline"]["rounds"] == [1.0, 1.0] and base["img_per_s"]["median"] > 0
        assert data["models"]["other"]["sizes"][size]["cpu_vs_baseline"]["median"] > 0
    shutil.copy(tiny_model, tmp_path / "tiny.onnx")
    with pytest.raises(SystemExit):
        encoders.main([str(tiny_model), str(tmp_path / "tiny.onnx"), "--image", str(image)])
