"""The model shipped in the package: its card matches the file, and it segments real SDD images well."""

from __future__ import annotations

import json

import pytest

from app.cli import main
from app.ml.cpu import cpu_info
from app.ml.model_card import load_card, sha256_file
from app.ml.shipped import resolve_model
from app.risk.taxonomy import CLASS_NAMES
from tests.conftest import SDD, need_shared


def test_shipped_model_exists_and_card_matches_sha256():
    path = resolve_model()
    card = load_card(path, verify=False)
    assert card.sha256 == sha256_file(path)
    assert card.classes == CLASS_NAMES
    assert path.stat().st_size < 25 * 1024 * 1024
    metrics = card.extra["metrics"]
    assert {"classes", "risk"} <= set(metrics) and len(metrics["classes"]["per_class_iou"]) == 24
    assert "non-commercial" in card.extra["licence"]


def test_evaluate_few_val_images_is_well_above_chance(tmp_path):
    sdd = need_shared(SDD)
    stems = (sdd / "val.txt").read_text().split()[:3]
    (tmp_path / "split.txt").write_text("\n".join(stems))
    rc = main(["evaluate", "--images", str(sdd / "images"), "--labels", str(sdd / "labels"), "--split",
               str(tmp_path / "split.txt"), "--json", str(tmp_path / "m.json"), "--threads", "2"])
    assert rc == 0
    m = json.loads((tmp_path / "m.json").read_text())
    assert m["images"] == 3
    # chance level for 24 classes is ~0.04 mIoU; the paper's model reaches 0.41 on its test set
    assert m["classes"]["acc"] > 0.75 and m["classes"]["miou"] > 0.25
    assert m["risk"]["acc"] > 0.8 and m["risk"]["miou"] > 0.4


def test_shipped_default_is_int8_with_its_float_source_beside_it():
    from app.ml.model_card import float_weights_file

    default = resolve_model()
    card = load_card(default)
    assert card.extra["quantization"]["kind"].startswith("static int8")
    source = float_weights_file(default)  # sha256 of the float model checked against the int8 card
    assert source != default and source.parent == default.parent
    float_card = load_card(source)
    # each card carries its own model's metrics, and the int8 one stays within 0.5 class-mIoU points
    assert card.extra["metrics"]["model"]["sha256"] == card.sha256
    assert float_card.extra["metrics"]["model"]["sha256"] == float_card.sha256
    assert card.extra["metrics"]["classes"]["miou"] >= float_card.extra["metrics"]["classes"]["miou"] - 0.005


@pytest.mark.torch
def test_torch_backend_on_the_default_runs_its_float_source():
    pytest.importorskip("torch")
    from app.imaging import read_image
    from app.ml.segmenter import Segmenter

    sdd = need_shared(SDD)
    img = read_image(sdd / "images" / f"{(sdd / 'val.txt').read_text().split()[0]}.jpg")
    int8 = Segmenter.from_path(resolve_model(), threads=2).predict(img).class_ids
    eager = Segmenter.from_path(resolve_model(), threads=2, backend="torch").predict(img).class_ids
    agreement = (int8 == eager).mean()
    # quantisation moves few pixels on every int8 kernel path (7-bit weights cannot saturate AVX2's
    # VPMADDUBSW; measured 0.990 on AVX2 and on AVX-512 VNNI, see docs/model-card.md)
    assert agreement > 0.98, f"int8 vs float agreement {agreement:.4f} on the {cpu_info()['int8_path']} path"
