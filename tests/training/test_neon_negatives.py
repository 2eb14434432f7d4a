"""NEON tree-crown crops as "no person here" negatives: the partial-label loss, the crops and their scales, a run."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytestmark = pytest.mark.torch

from app.risk.tables import default_table  # noqa: E402
from app.risk.taxonomy import IGNORE_INDEX, NUM_CLASSES, PERSON_CLASS_ID  # noqa: E402
from app.training.dataset import AugmentConfig, CropSampler  # noqa: E402
from app.training.neon import (  # noqa: E402
    NeonCrops,
    WithNegatives,
    level5_classes,
    neon_images,
    no_person_loss,
    product_scales,
)
from tests.conftest import SDD, need_shared, need_wheel  # noqa: E402

PEOPLE = level5_classes(default_table().levels)


def _logits(p_person: float, shape=(2, NUM_CLASSES, 3, 4)) -> torch.Tensor:
    """Logits whose softmax puts ``p_person`` on the person class and the rest evenly on the others."""
    p = torch.full(shape, (1 - p_person) / (NUM_CLASSES - 1))
    p[:, PERSON_CLASS_ID] = p_person
    return p.clamp_min(1e-30).log()


def test_level5_is_the_person_class():
    assert PEOPLE == [PERSON_CLASS_ID]


def test_the_no_person_loss_is_zero_without_people_and_grows_with_them():
    assert no_person_loss(_logits(0.0), PEOPLE).item() == pytest.approx(0.0, abs=1e-6)
    losses = [no_person_loss(_logits(p), PEOPLE).item() for p in (0.01, 0.1, 0.5, 0.9)]
    assert losses == pytest.approx([-np.log(1 - p) for p in (0.01, 0.1, 0.5, 0.9)], rel=1e-4)
    assert losses == sorted(losses)
    # stable where P(person) rounds to 1 in float32: no inf, no nan
    z = torch.zeros(1, NUM_CLASSES, 1, 1)
    z[:, PERSON_CLASS_ID] = 200.0
    assert 190 < no_person_loss(z, PEOPLE).item() < 210
    assert no_person_loss(torch.zeros(0, NUM_CLASSES, 2, 2), PEOPLE).item() == 0.0


def test_a_gradient_step_on_the_no_person_loss_lowers_p_person():
    g = torch.Generator().manual_seed(0)
    z = torch.randn(2, NUM_CLASSES, 4, 4, generator=g)
    z[:, PERSON_CLASS_ID] += 3.0
    z.requires_grad_(True)
    before = no_person_loss(z, PEOPLE)
    before.backward()
    with torch.no_grad():
        stepped = z - 0.5 * z.grad / z.grad.abs().max()
    assert no_person_loss(stepped, PEOPLE).item() < before.item()
    p_before = z.softmax(1)[:, PERSON_CLASS_ID].mean().item()
    assert stepped.softmax(1)[:, PERSON_CLASS_ID].mean().item() < p_before
    # only the person logit is pushed down; the others share the rise
    assert (z.grad[:, PERSON_CLASS_ID] > 0).all()


def test_product_scales_are_the_capped_plan_and_the_fitted_scale():
    # 10 cm/px against a 3.5 cm/px reference would be 2.86x: the plan caps upscaling at 2.5x; fitting never upscales
    assert product_scales(400, 400, (768, 512), 0.10, 3.5) == pytest.approx((2.5, 1.0))
    assert product_scales(1249, 1035, (768, 512), 0.10, 5.0) == pytest.approx((2.0, min(768 / 1249, 512 / 1035)))


def test_neon_crops_carry_no_labels_and_come_at_both_scales():
    images, record = neon_images(need_wheel().parent)
    assert len(images) == len(record["names"]) == 5 and not any("Pigeon" in n for n in record["names"])  # no birds
    assert "NEON" in record["attribution"] and "CC BY 4.0" in record["licence"]["images"]
    assert record["held_out"] == []
    one, held = neon_images(need_wheel().parent, ["OSBS_029"])
    assert len(one) == 1 and held["names"] == ["OSBS_029"] and len(held["held_out"]) == 4
    crops = NeonCrops(images, record["gsd_m"], 3.499, crop=96)
    assert crops.scales[0] == pytest.approx((2.5, 1.0))
    rng = np.random.default_rng(0)
    for _ in range(6):
        img, lab = crops.sample(rng)
        assert img.shape == (96, 96, 3) and img.dtype == np.uint8 and img.std() > 5
        assert lab.shape == (96, 96) and (lab == IGNORE_INDEX).all()


def test_with_negatives_mixes_neon_crops_into_the_batches_and_marks_them():
    sdd = need_shared(SDD)
    from app.training.dataset import load_pairs, read_split

    images, labels = load_pairs(sdd, read_split(sdd, sdd / "train.txt")[:2])
    base = CropSampler(images, labels, AugmentConfig(crop=96, working_box=(192, 128)), seed=0,
                       soft=[np.full((lab.shape[0] // 4, lab.shape[1] // 4, NUM_CLASSES), 10, np.uint8)
                             for lab in labels])
    neon, record = neon_images(need_wheel().parent)
    mixed = WithNegatives(base, NeonCrops(neon, record["gsd_m"], 3.499, crop=96, working_box=(192, 128)), 0.5)
    marks = []
    for _ in range(5):
        x, y, soft, on_neon = mixed.batch(4)
        assert x.shape == (4, 96, 96, 3) and soft.shape == (4, 24, 24, NUM_CLASSES) and on_neon.shape == (4,)
        assert not on_neon.all()  # at least one labelled sample per batch
        assert (y[on_neon] == IGNORE_INDEX).all() and not soft[on_neon].any()  # no label, no teacher
        assert (y[~on_neon] != IGNORE_INDEX).any()
        marks += on_neon.tolist()
    assert 0 < sum(marks) < len(marks)
    with pytest.raises(ValueError, match="share"):
        WithNegatives(base, mixed.crops, 1.0)


def test_a_run_with_neon_negatives_logs_their_loss_and_its_card_records_them(tmp_path, tiny_model):
    from app.training.export import export_checkpoint
    from app.training.train import TrainConfig, train

    sdd = need_shared(SDD)
    need_wheel()
    (tmp_path / "train.txt").write_text("\n".join((sdd / "train.txt").read_text().split()[:2]))
    (tmp_path / "val.txt").write_text((sdd / "val.txt").read_text().split()[0])
    cfg = TrainConfig(data_root=str(sdd), train_split=str(tmp_path / "train.txt"),
                      val_split=str(tmp_path / "val.txt"), out_dir=str(tmp_path / "run"), crop=96, batch=4,
                      input_w=192, input_h=128, epochs=1, max_minutes=None, lr=2e-3, warmup_iters=1, threads=1,
                      neon_negatives=0.5, neon_weight=0.7, neon_reference_cm=3.499,
                      neon_images=["OSBS_029", "2019_YELL_2_541000_4977000_image_crop"])
    train(cfg)
    ck = torch.load(tmp_path / "run" / "last.pt", weights_only=False)
    assert ck["state"]["neon_losses"] and min(ck["state"]["neon_losses"]) > 0
    assert "NEON negatives: 50 % of samples" in (tmp_path / "run" / "train.log").read_text()
    card, _ = export_checkpoint(tmp_path / "run" / "best.pt", tmp_path / "m.onnx", "neon", "0", [])
    neon = card.extra["training"]["neon_negatives"]
    assert neon["share"] == 0.5 and neon["weight"] == 0.7 and "NEON" in neon["attribution"]
    assert neon["scales"][0] == [2.5, round(128 / 400, 3)] and len(neon["scales"]) == 2
    assert "SOAP_031" in neon["held_out"] and "OSBS_029" not in neon["held_out"]
    # resumed with another weight: the card keeps the settings of both parts
    first = ck["state"]["iter"]
    train(replace(cfg, epochs=2, neon_weight=2.0, resume=True))
    card, _ = export_checkpoint(tmp_path / "run" / "last.pt", tmp_path / "m2.onnx", "neon", "0", [])
    neon = card.extra["training"]["neon_negatives"]
    assert neon["weight"] == 2.0 and neon["from_iter"] == first and neon["before"]["weight"] == 0.7
    assert "NEON negatives changed at iter" in (tmp_path / "run" / "train.log").read_text()
    with pytest.raises(ValueError, match="reference GSD"):
        train(replace(cfg, neon_reference_cm=None, out_dir=str(tmp_path / "r2")))
