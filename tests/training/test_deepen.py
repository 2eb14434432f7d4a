"""Deepening a trained Lite0 into a Lite1 (app.training.deepen): the deeper network starts as the trained one's
function, its added blocks can learn, encoders that do not nest are refused, and ``start_model`` deepens when the
start model's card names a shallower Lite."""

from __future__ import annotations

import pytest

pytestmark = pytest.mark.torch

torch = pytest.importorskip("torch")

from app.ml.architectures import LiteSegFormer, build_model  # noqa: E402
from app.risk.taxonomy import NUM_CLASSES  # noqa: E402
from app.training.deepen import block_map, deepen, stages  # noqa: E402


def trained_lite0() -> LiteSegFormer:
    """A Lite0 with random weights and BatchNorm statistics, standing for a trained one."""
    torch.manual_seed(0)
    model = build_model("lite0-segformer", NUM_CLASSES, pretrained=False)
    with torch.no_grad():
        for m in model.modules():
            if isinstance(m, torch.nn.BatchNorm2d):
                m.running_mean.uniform_(-0.5, 0.5)
                m.running_var.uniform_(0.5, 2.0)
                m.weight.uniform_(0.5, 1.5)
                m.bias.uniform_(-0.2, 0.2)
    return model.eval()


def test_lite1_nests_lite0_with_one_added_block_per_middle_stage():
    lite0, lite1 = (build_model(a, NUM_CLASSES, pretrained=False) for a in ("lite0-segformer", "lite1-segformer"))
    assert [len(s) for s in stages(lite0)] == [1, 2, 2, 3, 3, 4, 1]
    assert [len(s) for s in stages(lite1)] == [1, 3, 3, 4, 4, 5, 1]
    mapping, added = block_map(lite0, lite1)
    assert added == [3, 6, 10, 14, 19]
    assert mapping == {0: 0, 1: 1, 2: 2, 4: 3, 5: 4, 7: 5, 8: 6, 9: 7, 11: 8, 12: 9, 13: 10, 15: 11, 16: 12,
                       17: 13, 18: 14, 20: 15}


def test_the_deepened_network_starts_as_the_trained_one_and_its_added_blocks_learn():
    source = trained_lite0()
    torch.manual_seed(1)
    model = build_model("lite1-segformer", NUM_CLASSES, pretrained=False)
    x = torch.randn(2, 3, 64, 96)
    before = model.eval()(x)
    done = deepen(model, source)
    assert done["added"] == [3, 6, 10, 14, 19]
    with torch.no_grad():
        want, got = source(x), model.eval()(x)
    assert not torch.allclose(before, got)  # the load did something
    torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-5)
    model.train()
    model(x).square().mean().backward()
    for j in done["added"]:
        assert model.blocks[j]._bn2.weight.grad.abs().sum() > 0  # the zero scale is not stuck at zero


def test_encoders_that_do_not_nest_are_refused():
    lite0, lite1, lite2 = (build_model(a, NUM_CLASSES, pretrained=False)
                           for a in ("lite0-segformer", "lite1-segformer", "lite2-segformer"))
    with pytest.raises(ValueError, match="fewer than"):
        block_map(lite1, lite0)
    with pytest.raises(ValueError, match="differ in shape"):
        block_map(lite0, lite2)  # Lite2 is wider


def test_start_model_deepens_a_shallower_start_named_by_its_card(tmp_path):
    from app.ml.model_card import write_card
    from app.training.export import build_card, export_onnx
    from app.training.train import TrainConfig, start_model

    source = trained_lite0()
    path = export_onnx(source, tmp_path / "start.onnx", 64, 96)
    write_card(build_card(path, "lite0-segformer", "start", "0", 96, 64), path)
    cfg = TrainConfig(data_root=str(tmp_path), arch="lite1-segformer", init_from=str(path), pretrained=False)
    model = start_model(cfg).eval()
    assert len(model.blocks) == 21
    x = torch.randn(1, 3, 64, 96)
    with torch.no_grad():
        torch.testing.assert_close(model(x), source(x), rtol=1e-5, atol=1e-5)
    same = start_model(TrainConfig(data_root=str(tmp_path), init_from=str(path), pretrained=False)).eval()
    with torch.no_grad():
        torch.testing.assert_close(same(x), source(x), rtol=1e-5, atol=1e-5)
