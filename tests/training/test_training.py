"""Training smoke test (loss falls, checkpoints resume) and export parity, on two real SDD images."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytestmark = pytest.mark.torch

torch = pytest.importorskip("torch")

from app.imaging import read_image  # noqa: E402
from app.ml.model_card import load_card  # noqa: E402
from app.ml.segmenter import Segmenter  # noqa: E402
from app.training.train import TrainConfig, train  # noqa: E402
from tests.conftest import SDD, need_shared  # noqa: E402


def _cfg(tmp_path, **kw) -> TrainConfig:
    sdd = need_shared(SDD)
    stems = (sdd / "train.txt").read_text().split()[:2]
    (tmp_path / "train.txt").write_text("\n".join(stems))
    (tmp_path / "val.txt").write_text((sdd / "val.txt").read_text().split()[0])
    base = dict(data_root=str(sdd), train_split=str(tmp_path / "train.txt"), val_split=str(tmp_path / "val.txt"),
                out_dir=str(tmp_path / "run"), crop=96, batch=2, input_w=192, input_h=128, samples_per_image=4,
                max_minutes=None, lr=2e-3, warmup_iters=1, threads=1, rare_prob=0.0)
    return TrainConfig(**{**base, **kw})


def test_loss_falls_and_checkpoint_resumes(tmp_path):
    first = train(_cfg(tmp_path, epochs=3))
    losses = first["losses"]
    assert len(losses) == 12 and first["epochs"] == 3
    assert np.mean(losses[-3:]) < np.mean(losses[:3])  # it learns something on two images
    ck = torch.load(tmp_path / "run" / "last.pt", weights_only=False)
    assert ck["state"]["iter"] == 12
    resumed = train(_cfg(tmp_path, epochs=5, resume=True))
    assert resumed["iterations"] == 20 and resumed["epochs"] == 5
    assert resumed["losses"][:12] == losses  # history carried over, not restarted
    log = (tmp_path / "run" / "train.log").read_text()
    assert "resumed at iter 12" in log
    assert json.loads((tmp_path / "run" / "summary.json").read_text())["iterations"] == 20
    assert (tmp_path / "run" / "best.pt").exists()


def test_export_parity_and_card(tmp_path):
    from app.training.export import export_checkpoint

    train(_cfg(tmp_path, epochs=1))
    sample = read_image(SDD / "images" / f"{(SDD / 'val.txt').read_text().split()[0]}.jpg")[:256, :384]
    onnx_path = tmp_path / "m.onnx"
    card, check = export_checkpoint(tmp_path / "run" / "best.pt", onnx_path, "smoke", "0", [sample])
    assert check["argmax_agreement"] > 0.999 and check["max_abs_logit_diff"] < 1e-3
    assert load_card(onnx_path).sha256 == card.sha256  # verify=True recomputes the file's hash
    assert card.input_width == 192 and card.extra["training"]["iterations"] == 4
    assert "non-commercial" in card.extra["licence"]
    a = Segmenter.from_path(onnx_path).predict(sample)
    b = Segmenter.from_path(onnx_path, backend="torch").predict(sample)
    assert (a.class_ids == b.class_ids).mean() > 0.999


def test_a_fine_tune_keeps_the_start_models_class_weights(tmp_path):
    from app.training.dataset import class_frequencies, class_weights, load_pairs
    from app.training.export import export_checkpoint

    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    first = train(_cfg(tmp_path / "a", epochs=1))
    sample = read_image(SDD / "images" / f"{(SDD / 'val.txt').read_text().split()[0]}.jpg")[:256, :384]
    onnx_path = tmp_path / "m.onnx"
    card, _ = export_checkpoint(tmp_path / "a" / "run" / "best.pt", onnx_path, "smoke", "0", [sample])
    assert card.extra["training"]["class_weights"] == first["class_weights"]  # the card records the loss weights
    # a fine-tune on other images: recomputed weights would differ, the start model's are kept
    stems = (SDD / "train.txt").read_text().split()[5:7]
    own = class_weights(class_frequencies(load_pairs(SDD, stems)[1])).tolist()
    assert own != first["class_weights"]
    (tmp_path / "b" / "train.txt").write_text("\n".join(stems))
    tuned = train(_cfg(tmp_path / "b", epochs=1, init_from=str(onnx_path), pretrained=False,
                       train_split=str(tmp_path / "b" / "train.txt")))
    assert tuned["class_weights"] == first["class_weights"]
    assert "the start model's" in (tmp_path / "b" / "run" / "train.log").read_text()


def test_base_per_epoch_sets_the_epoch_by_the_extras_and_a_share_of_the_split(tmp_path):
    """Two split images and one extra pair, 4 crops per image in batches of 2: an epoch is 6 iterations over
    all three images, 4 with ``base_per_epoch=1`` (the extra and one image's worth of split crops), 2 with 0
    (the extra alone); 0 with no extras is refused."""
    stem = (SDD / "train.txt").read_text().split()[9]
    extra = [(str(SDD / "images" / f"{stem}.jpg"), str(SDD / "labels" / f"{stem}.png"))]
    iterations = {}
    for m in (None, 1, 0):
        (tmp_path / str(m)).mkdir()
        iterations[m] = train(_cfg(tmp_path / str(m), epochs=1, extra_train=extra, base_per_epoch=m))["iterations"]
    assert iterations == {None: 6, 1: 4, 0: 2}
    with pytest.raises(ValueError, match="an epoch of nothing"):
        train(_cfg(tmp_path, epochs=1, base_per_epoch=0))


def test_factorized_head_equals_standard_head():
    """The export's reordered decode head computes the same logits as SegFormer's (BatchNorm folded in)."""
    from app.ml.architectures import LiteSegFormer

    torch.manual_seed(0)
    model = LiteSegFormer(24, pretrained=False).eval()
    bn = model.head.batch_norm
    with torch.no_grad():  # non-trivial statistics, so the fold of BatchNorm into the projections matters
        bn.running_mean.uniform_(-1, 1), bn.running_var.uniform_(0.5, 2), bn.weight.uniform_(0.5, 2)
        bn.bias.uniform_(-1, 1)
    x = torch.randn(2, 3, 96, 160)
    with torch.inference_mode():
        standard = model(x)
        model.factorized_head = True
        factorized = model(x)
    assert factorized.shape == standard.shape == (2, 24, 24, 40)
    torch.testing.assert_close(factorized, standard, rtol=1e-4, atol=1e-4)


def test_export_traces_the_factorized_head(tmp_path):
    """The exported graph has no 4D->D fusion convolution, yet keeps every trained parameter by name."""
    import onnx

    from app.ml.architectures import LiteSegFormer
    from app.training.export import export_onnx

    model = LiteSegFormer(24, pretrained=False).eval()
    graph = onnx.load(export_onnx(model, tmp_path / "m.onnx", 128, 192)).graph
    assert not model.factorized_head  # restored for eager use
    inits = {i.name: i for i in graph.initializer}
    assert "head.linear_fuse.weight" in inits and tuple(inits["head.linear_fuse.weight"].dims) == (256, 1024, 1, 1)
    conv_weights = {n.input[1] for n in graph.node if n.op_type == "Conv"}
    assert "head.linear_fuse.weight" not in conv_weights  # it is only multiplied into the stage projections


@pytest.mark.parametrize("arch, channels", [("lite0-segformer", (24, 40, 112, 320)),
                                            ("lite1-segformer", (24, 40, 112, 320)),
                                            ("lite2-segformer", (24, 48, 120, 352))])
def test_lite_encoders_tap_strides_4_to_32(arch, channels):
    """Each EfficientNet-Lite variant feeds the head its stride 4/8/16/32 features, whatever its depth."""
    from app.ml.architectures import build_model

    model = build_model(arch, 24, pretrained=False).eval()
    assert model.stage_channels == channels
    feats, x = [], model.stem(torch.zeros(1, 3, 64, 96))
    for i, block in enumerate(model.blocks):
        x = block(x)
        if i in model.taps:
            feats.append(tuple(x.shape[1:]))
    assert feats == [(c, 64 // s, 96 // s) for c, s in zip(channels, (4, 8, 16, 32))]
    with torch.inference_mode():
        assert model(torch.zeros(1, 3, 64, 96)).shape == (1, 24, 16, 24)


def test_freeze_bn_keeps_the_running_statistics_and_still_learns(tmp_path):
    from app.ml.architectures import build_model
    from app.training.train import train_mode

    model = train_mode(build_model("lite0-segformer", 24, False), freeze_bn=True)
    bns = [m for m in model.modules() if isinstance(m, torch.nn.modules.batchnorm._BatchNorm)]
    assert bns and not any(m.training for m in bns) and model.head.training  # the rest trains
    before = [m.running_mean.clone() for m in bns]
    model(torch.randn(2, 3, 64, 64) * 3 + 1)
    assert all(torch.equal(a, m.running_mean) for a, m in zip(before, bns, strict=True))
    train_mode(model)  # plain train mode: every layer trains
    assert all(m.training for m in bns)
    frozen = train(_cfg(tmp_path, epochs=2, freeze_bn=True))
    assert frozen["iterations"] == 8 and all(np.isfinite(frozen["losses"]))


def test_freeze_encoder_trains_the_decode_head_only(tmp_path):
    from app.ml.architectures import build_model

    torch.manual_seed(0)  # train() seeds torch the same way before it builds the model
    start = build_model("lite0-segformer", 24, True).state_dict()
    run = train(_cfg(tmp_path, epochs=1, freeze_encoder=True))
    assert run["iterations"] == 4 and all(np.isfinite(run["losses"]))
    end = torch.load(tmp_path / "run" / "last.pt", weights_only=False)["model"]
    encoder = [k for k in start if not k.startswith("head.")]
    assert encoder and all(torch.equal(start[k], end[k]) for k in encoder)  # weights and BatchNorm statistics
    head = [k for k in start if k.startswith("head.") and start[k].is_floating_point()]
    assert any(not torch.equal(start[k], end[k]) for k in head)  # the head learnt


def test_weight_average_ramps_its_decay_and_copies_integer_buffers():
    from app.training.train import WeightAverage

    model = torch.nn.Sequential(torch.nn.Conv2d(1, 1, 1), torch.nn.BatchNorm2d(1))
    with torch.no_grad():
        model[0].weight.fill_(0.0)
    average = WeightAverage(model, decay=0.9)
    with torch.no_grad():
        model[0].weight.fill_(1.0)
    model[1].num_batches_tracked.fill_(7)
    average.update(model)  # first update: decay min(0.9, 2/11)
    assert average.model[0].weight.item() == pytest.approx(1 - 2 / 11)
    assert average.model[1].num_batches_tracked.item() == 7
    for _ in range(200):
        average.update(model)
    assert average.model[0].weight.item() == pytest.approx(1.0, abs=1e-6)
    assert not any(p.requires_grad for p in average.model.parameters())


def test_ema_run_keeps_the_averaged_weights_in_best_and_resumes(tmp_path):
    first = train(_cfg(tmp_path, epochs=2, ema=0.9))
    assert all("raw_class_miou" in rec for rec in first["history"])
    best = torch.load(tmp_path / "run" / "best.pt", weights_only=False)
    last = torch.load(tmp_path / "run" / "last.pt", weights_only=False)
    assert last["ema"]["updates"] == 8
    key = next(k for k, v in last["model"].items() if v.dtype.is_floating_point and v.ndim == 4)
    assert not torch.equal(last["model"][key], last["ema"]["model"][key])  # the average is not the raw weights
    assert torch.equal(best["model"][key], best["ema"]["model"][key])  # best.pt holds the validated average
    from app.training.export import export_checkpoint

    sample = read_image(SDD / "images" / f"{(SDD / 'val.txt').read_text().split()[0]}.jpg")[:128, :192]
    card, check = export_checkpoint(tmp_path / "run" / "best.pt", tmp_path / "m.onnx", "smoke", "0", [sample])
    assert card.extra["training"]["ema"] == 0.9 and check["argmax_agreement"] > 0.999
    resumed = train(_cfg(tmp_path, epochs=3, ema=0.9, resume=True))
    assert resumed["iterations"] == 12
    assert torch.load(tmp_path / "run" / "last.pt", weights_only=False)["ema"]["updates"] == 12
    with pytest.raises(ValueError, match="without a weight average"):
        train(_cfg(tmp_path, epochs=4, resume=True, ema=0.9, out_dir=str(_plain_run(tmp_path))))


def _plain_run(tmp_path):
    out = tmp_path / "plain"
    train(_cfg(tmp_path, epochs=1, out_dir=str(out)))
    return out


def test_blend_with_start_is_the_weight_space_mean_of_start_and_tuned(tmp_path):
    """keep 1 gives the start's weights, 0 the tuned ones, 0.25 the point a quarter of the way to the start;
    integer buffers stay the tuned model's, and a share outside [0, 1] is refused."""
    from app.ml.architectures import LiteSegFormer
    from app.training.export import export_onnx
    from app.training.train import blend_with_start

    torch.manual_seed(0)
    start = LiteSegFormer(24, pretrained=False).eval()
    start_path = export_onnx(start, tmp_path / "start.onnx", 128, 192)
    tuned = LiteSegFormer(24, pretrained=False).eval()  # other random weights stand for a fine-tune's
    tuned_state = {k: v.clone() for k, v in tuned.state_dict().items()}
    start_state = start.state_dict()
    floats = [k for k, v in tuned_state.items() if v.is_floating_point()]
    assert any(not torch.equal(start_state[k], tuned_state[k]) for k in floats)

    def blended(keep):
        model = LiteSegFormer(24, pretrained=False).eval()
        model.load_state_dict(tuned_state)
        return blend_with_start(model, str(start_path), keep).state_dict()

    one, zero, quarter = blended(1.0), blended(0.0), blended(0.25)
    for k in floats:
        torch.testing.assert_close(one[k], start_state[k])
        torch.testing.assert_close(zero[k], tuned_state[k])
        torch.testing.assert_close(quarter[k], 0.25 * start_state[k] + 0.75 * tuned_state[k])
    ints = [k for k, v in tuned_state.items() if not v.is_floating_point()]
    assert all(torch.equal(quarter[k], tuned_state[k]) for k in ints)
    with pytest.raises(ValueError, match="within"):
        blended(1.5)
