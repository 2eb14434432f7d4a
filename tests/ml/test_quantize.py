"""int8 quantisation (``groundrisk quantize``): a real QDQ model from a real float one, its card's link to
the float source, and the float weights the torch backend and fine-tuning read through that link."""

from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image

from app.cli import main
from app.ml.backends import onnx_state_dict
from app.ml.model_card import ModelCardError, float_weights_file, load_card, write_card
from app.ml.segmenter import Segmenter
from tests.conftest import make_tiny_model


@pytest.fixture
def calibration_set(tmp_path, rgb_image):
    """An SDD-shaped folder (images/ + train.txt) of four real JPEG files."""
    (tmp_path / "sdd" / "images").mkdir(parents=True)
    stems = []
    for i in range(4):
        img = np.roll(rgb_image, 37 * i, axis=1)
        Image.fromarray(img).save(tmp_path / "sdd" / "images" / f"{i:03d}.jpg", quality=95)
        stems.append(f"{i:03d}")
    (tmp_path / "sdd" / "train.txt").write_text("\n".join(stems) + "\n")
    return tmp_path / "sdd"


def test_quantize_cli_writes_int8_model_linked_to_its_float_source(tmp_path, calibration_set, rgb_image, capsys):
    from app.ml.model_card import write_card_section

    (tmp_path / "m").mkdir()
    float_path = make_tiny_model(tmp_path / "m" / "tiny.onnx")
    write_card_section(float_path, "calibration", {"temperature": 1.5})  # the float model's own measurement
    out = tmp_path / "m" / "tiny-int8.onnx"
    assert main(["quantize", str(float_path), "--out", str(out), "--data", str(calibration_set),
                 "--calibration", "3"]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed["calibration_images"] == 3
    card = load_card(out)  # sha256 verified
    assert card.name == "tiny-test-int8" and card.extra["metrics"] == {}  # the float model's metrics are not its own
    assert "calibration" not in card.extra and "gsd" in card.extra  # measured again for int8; facts carried over
    source = card.extra["quantization"]["source"]
    assert source == {"file": "tiny.onnx", "sha256": load_card(float_path).sha256}
    assert float_weights_file(out) == float_path and float_weights_file(float_path) == float_path
    assert set(onnx_state_dict(out)) == {"w1", "w2", "b2"}  # the float initializers, not the quantised ones
    # the int8 model really is quantised and still segments like the float one
    import onnx

    ops = {n.op_type for n in onnx.load(str(out)).graph.node}
    assert {"QuantizeLinear", "DequantizeLinear"} <= ops
    a = Segmenter.from_path(float_path, threads=1).predict(rgb_image).class_ids
    b = Segmenter.from_path(out, threads=1).predict(rgb_image).class_ids
    assert (a == b).mean() > 0.9


def test_quantize_records_given_metrics_and_is_deterministic(tmp_path, calibration_set):
    float_path = make_tiny_model(tmp_path / "tiny.onnx")
    metrics = tmp_path / "eval.json"
    metrics.write_text(json.dumps({"classes": {"miou": 0.5}}))
    args = ["quantize", str(float_path), "--data", str(calibration_set), "--calibration", "2"]
    assert main([*args, "--out", str(tmp_path / "a.onnx"), "--metrics", str(metrics)]) == 0
    assert main([*args, "--out", str(tmp_path / "b.onnx")]) == 0
    assert load_card(tmp_path / "a.onnx").extra["metrics"] == {"classes": {"miou": 0.5}}
    assert (tmp_path / "a.onnx").read_bytes() == (tmp_path / "b.onnx").read_bytes()


def test_float_source_must_be_present_and_unchanged(tmp_path, calibration_set):
    float_path = make_tiny_model(tmp_path / "tiny.onnx")
    out = tmp_path / "q.onnx"
    assert main(["quantize", str(float_path), "--out", str(out), "--data", str(calibration_set),
                 "--calibration", "2"]) == 0
    make_tiny_model(float_path, seed=1)  # a different float model under the same name
    with pytest.raises(ModelCardError, match="not the float model"):
        float_weights_file(out)
    float_path.unlink()
    with pytest.raises(ModelCardError, match="not next to it"):
        onnx_state_dict(out)
    card = load_card(out)
    write_card(card.__class__(**{**card.__dict__, "extra": {}}), out)  # a card without the link: the file itself
    assert float_weights_file(out) == out


def test_quantize_without_a_train_split_is_a_one_line_error(tmp_path, capsys):
    float_path = make_tiny_model(tmp_path / "tiny.onnx")
    assert main(["quantize", str(float_path), "--out", str(tmp_path / "q.onnx"), "--data", str(tmp_path)]) == 2
    assert "no train split" in capsys.readouterr().err
    (tmp_path / "elsewhere").mkdir()
    assert main(["quantize", str(float_path), "--out", str(tmp_path / "elsewhere" / "q.onnx")]) == 2
    assert "--out must be in" in capsys.readouterr().err
