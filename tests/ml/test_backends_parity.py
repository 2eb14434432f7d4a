"""ONNX Runtime vs eager torch on one exported file, and the model card that guards it."""

from __future__ import annotations

import json
import shutil
import warnings

import numpy as np
import pytest

from app.ml.backends import OnnxBackend, onnx_state_dict
from app.ml.model_card import ModelCard, ModelCardError, card_path_for, load_card, sha256_file, write_card
from app.ml.processing import IMAGENET_MEAN, IMAGENET_STD, normalize, pad_to_stride
from app.ml.segmenter import Segmenter
from app.risk.taxonomy import CLASS_NAMES, NUM_CLASSES

pytestmark = pytest.mark.torch

torch = pytest.importorskip("torch")
pytest.importorskip("efficientnet_lite_pytorch")

ARCH = "lite0-segformer"


def _scene(w: int = 384, h: int = 256) -> np.ndarray:
    """A synthetic aerial-ish scene: smooth colour field plus a few sharp rectangles (roads, roofs)."""
    rng = np.random.default_rng(42)
    import cv2

    small = rng.integers(0, 256, (h // 32, w // 32, 3)).astype(np.uint8)
    img = cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC)
    img[40:80, :] = (90, 90, 95)
    img[150:220, 200:300] = (180, 60, 50)
    return np.ascontiguousarray(img)


def _export(tmp_path_factory, randomise_bn: bool):
    from app.ml.architectures import build_model
    from app.training.export import build_card, export_onnx

    torch.manual_seed(0)
    model = build_model(ARCH, NUM_CLASSES, pretrained=False).eval()
    if randomise_bn:
        # like a trained network: BatchNorm affine parameters and running statistics all distinct
        with torch.no_grad():
            for m in model.modules():
                if isinstance(m, torch.nn.BatchNorm2d):
                    m.weight.uniform_(0.5, 1.5)
                    m.bias.normal_(0, 0.1)
                    m.running_mean.normal_(0, 0.1)
                    m.running_var.uniform_(0.5, 2.0)
    with warnings.catch_warnings():
        # the TorchScript exporter's own notice that it skipped folding a Slice (folding is off anyway)
        warnings.filterwarnings("ignore", message="Constant folding", category=UserWarning)
        path = export_onnx(model, tmp_path_factory.mktemp("export") / "lite0.onnx", height=256, width=384)
    card = build_card(path, ARCH, "parity-test", "0.0", 384, 256)
    write_card(card, path)
    return model, path


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """A freshly initialised lite0-segformer (torch.manual_seed(0)) exported to ONNX with its card."""
    return _export(tmp_path_factory, randomise_bn=False)


@pytest.fixture(scope="module")
def exported_trained_like(tmp_path_factory):
    """The same network with random BatchNorm parameters/statistics (no two parameter tensors equal)."""
    return _export(tmp_path_factory, randomise_bn=True)


def test_export_writes_file_and_card(exported):
    _, path = exported
    assert path.is_file() and not path.with_suffix(".tmp.onnx").exists()
    card = load_card(path)  # sha256 verified
    assert card.architecture == ARCH
    assert card.classes == CLASS_NAMES
    assert (card.input_width, card.input_height) == (384, 256)
    np.testing.assert_allclose(card.mean_array, IMAGENET_MEAN)
    np.testing.assert_allclose(card.std_array, IMAGENET_STD)
    assert card.sha256 == sha256_file(path)
    assert card.onnx_file == "lite0.onnx"
    assert "licence" in card.extra and "created" in card.extra


@pytest.mark.parametrize("which", ["exported", "exported_trained_like"])
def test_onnx_keeps_parameter_names(request, which):
    # onnx_state_dict must yield every parameter and buffer under its torch name. In a freshly initialised
    # network BatchNorm weight == running_var (ones) and bias == running_mean (zeros); the exporter
    # de-duplicates equal initializers and turns the duplicates into Identity nodes.
    model, path = request.getfixturevalue(which)
    weights = onnx_state_dict(path)
    own = {k: v for k, v in model.state_dict().items() if not k.endswith("num_batches_tracked")}
    assert set(own) <= set(weights)
    for k in list(own)[:: max(1, len(own) // 20)]:
        np.testing.assert_array_equal(weights[k], own[k].numpy())


def test_onnx_logits_match_eager_torch(exported):
    model, path = exported
    x, _ = pad_to_stride(normalize(_scene(), IMAGENET_MEAN, IMAGENET_STD))
    with torch.inference_mode():
        ref = model(torch.from_numpy(x[None])).numpy()[0]
    got = OnnxBackend(path, threads=1).run(x[None])
    assert got.shape == ref.shape == (NUM_CLASSES, 64, 96)
    assert np.abs(got - ref).max() < 1e-3


def test_dynamic_input_size(exported):
    _, path = exported
    be = OnnxBackend(path, threads=1)
    out = be.run(np.zeros((1, 3, 160, 224), np.float32))  # not the export size
    assert out.shape == (NUM_CLASSES, 40, 56)


@pytest.mark.parametrize("which", ["exported", "exported_trained_like"])
def test_torch_and_onnxruntime_segmenters_agree(request, which):
    _, path = request.getfixturevalue(which)
    img = _scene()
    ort_seg = Segmenter.from_path(path, threads=1)
    torch_seg = Segmenter.from_path(path, threads=1, backend="torch")
    assert ort_seg.backend.name == "onnxruntime" and torch_seg.backend.name == "torch"
    a, b = ort_seg.predict(img), torch_seg.predict(img)
    assert a.class_ids.shape == b.class_ids.shape == (256, 384)
    agree = (a.class_ids == b.class_ids).mean()
    assert agree >= 0.999, agree
    assert np.abs(a.confidence - b.confidence).max() < 1e-3


def test_torch_backend_refuses_foreign_onnx(tiny_model):
    # the tiny conv net's initializers (w1, w2, b2) are not lite0-segformer parameters
    from app.ml.backends import TorchBackend

    with pytest.raises(ValueError, match="ONNX initializers lack"):
        TorchBackend(tiny_model, ARCH, NUM_CLASSES)


# --------------------------------------------------------------------------------------------- model card


@pytest.fixture
def model_copy(tiny_model, tmp_path):
    dst = tmp_path / "copy.onnx"
    shutil.copy(tiny_model, dst)
    shutil.copy(card_path_for(tiny_model), card_path_for(dst))
    return dst


def test_card_path_for():
    assert card_path_for("/x/y/model.onnx").name == "model.card.json"


def test_sha256_mismatch_raises(model_copy):
    load_card(model_copy)  # intact copy passes
    with open(model_copy, "ab") as f:
        f.write(b"\0")
    with pytest.raises(ModelCardError, match="does not match its card"):
        load_card(model_copy)
    with pytest.raises(ModelCardError, match="does not match its card"):
        Segmenter.from_path(model_copy)
    # without verification the card still loads
    assert load_card(model_copy, verify=False).name == "tiny-test"


def test_missing_card(model_copy):
    card_path_for(model_copy).unlink()
    with pytest.raises(ModelCardError, match="model card not found next to copy.onnx"):
        load_card(model_copy)


def test_card_not_json(model_copy):
    card_path_for(model_copy).write_text("{not json", encoding="utf-8")
    with pytest.raises(ModelCardError, match="not valid JSON"):
        load_card(model_copy)


@pytest.mark.parametrize("drop", ["name", "classes", "input", "sha256"])
def test_card_missing_field(model_copy, drop):
    p = card_path_for(model_copy)
    data = json.loads(p.read_text(encoding="utf-8"))
    del data[drop]
    p.write_text(json.dumps(data), encoding="utf-8")
    with pytest.raises(ModelCardError, match="missing or has a bad field"):
        load_card(model_copy)


def test_card_bad_input_field(model_copy):
    p = card_path_for(model_copy)
    data = json.loads(p.read_text(encoding="utf-8"))
    data["input"]["width"] = "wide"
    p.write_text(json.dumps(data), encoding="utf-8")
    with pytest.raises(ModelCardError, match="missing or has a bad field"):
        load_card(model_copy)


def test_card_round_trip_keeps_extra(tmp_path):
    card = ModelCard(
        name="n",
        version="1",
        architecture=ARCH,
        classes=CLASS_NAMES,
        input_width=768,
        input_height=512,
        mean=(1.0, 2.0, 3.0),
        std=(4.0, 5.0, 6.0),
        onnx_file="m.onnx",
        sha256="ab" * 32,
        extra={"metrics": {"miou": 0.5}, "licence": "x"},
    )
    back = ModelCard.from_dict(json.loads(json.dumps(card.to_dict())))
    assert back == card
    assert back.extra == {"metrics": {"miou": 0.5}, "licence": "x"}
    # write_card puts it beside the model and leaves no temporary file
    path = write_card(card, tmp_path / "m.onnx")
    assert path == tmp_path / "m.card.json"
    assert not list(tmp_path.glob("*.tmp"))
    assert ModelCard.from_dict(json.loads(path.read_text(encoding="utf-8"))) == card
