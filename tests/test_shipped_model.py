"""The model shipped in the package: its card matches the file, and it segments real SDD images well."""

from __future__ import annotations

import json

from app.cli import main
from app.ml.model_card import load_card, sha256_file
from app.ml.shipped import resolve_model
from app.risk.taxonomy import CLASS_NAMES

from .conftest import SDD, need_shared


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
