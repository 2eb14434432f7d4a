"""Distillation: the KD loss, the teacher's soft-target cache, soft maps warped with their crops, hard negatives."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytestmark = pytest.mark.torch

from app.risk.taxonomy import NUM_CLASSES  # noqa: E402
from app.training.dataset import AugmentConfig, CropSampler  # noqa: E402
from app.training.distill import build_cache, encode_probs, kd_loss, load_cache, soft_warp_matrix  # noqa: E402
from tests.conftest import SDD, need_shared  # noqa: E402


def _probs(logits: torch.Tensor) -> np.ndarray:
    return logits.softmax(1).numpy()


def test_kd_loss_is_near_zero_for_the_teachers_own_distribution_and_grows_away_from_it():
    g = torch.Generator().manual_seed(0)
    teacher = torch.randn(2, NUM_CLASSES, 6, 5, generator=g) * 3
    soft = torch.from_numpy(np.stack([encode_probs(p) for p in _probs(teacher)]))
    assert soft.shape == (2, 6, 5, NUM_CLASSES) and soft.dtype == torch.uint8
    same = kd_loss(teacher, soft).item()
    other = kd_loss(torch.randn(2, NUM_CLASSES, 6, 5, generator=g) * 3, soft).item()
    assert same < 0.02 < 1.0 < other  # only the uint8 rounding separates the teacher from itself


def test_kd_loss_leaves_out_uncovered_pixels_and_scales_by_t_squared():
    g = torch.Generator().manual_seed(1)
    teacher, student = torch.randn(1, NUM_CLASSES, 4, 4, generator=g), torch.randn(1, NUM_CLASSES, 4, 4, generator=g)
    soft = torch.from_numpy(encode_probs(_probs(teacher)[0])[None].copy())
    cut = soft.clone()
    cut[:, 2:] = 0  # outside the source image: no target
    garbage = student.clone()
    garbage[:, :, 2:] = 50.0  # whatever the student says there does not count
    assert kd_loss(garbage, cut).item() == pytest.approx(kd_loss(student[:, :, :2], soft[:, :2]).item(), rel=1e-5)
    assert kd_loss(student, torch.zeros_like(soft)).item() == 0.0
    # at T the teacher's decoded log-probabilities and the student's logits are divided by T, the KL times T^2
    t = 2.0
    q = soft.permute(0, 3, 1, 2).float()
    log_t = torch.log_softmax(torch.log((q / q.sum(1, keepdim=True)).clamp_min(1e-4)) / t, 1)
    log_s = torch.log_softmax(student / t, 1)
    expected = (log_t.exp() * (log_t - log_s)).sum(1).mean() * t * t
    assert kd_loss(student, soft, t).item() == pytest.approx(expected.item(), rel=1e-5)


def test_kd_loss_gradient_moves_the_student_towards_the_teacher():
    g = torch.Generator().manual_seed(2)
    soft = torch.from_numpy(encode_probs(_probs(torch.randn(1, NUM_CLASSES, 3, 3, generator=g) * 2)[0])[None].copy())
    student = torch.zeros(1, NUM_CLASSES, 3, 3, requires_grad=True)
    before = kd_loss(student, soft)
    before.backward()
    with torch.no_grad():
        after = kd_loss(student - 1.0 * student.grad, soft)
    assert after.item() < before.item()


def _write_images(folder, n: int = 2) -> list[str]:
    folder.mkdir(parents=True)
    rng = np.random.default_rng(0)
    stems = [f"{i:03d}" for i in range(n)]
    for s in stems:
        small = rng.integers(0, 256, (12, 18, 3), dtype=np.uint8)
        cv2.imwrite(str(folder / f"{s}.jpg"), cv2.resize(small, (300, 200), interpolation=cv2.INTER_LINEAR))
    return stems


def test_soft_target_cache_is_built_once_resumed_and_refuses_another_teacher(tmp_path, tiny_model):
    from app.imaging import read_image
    from app.ml.segmenter import Segmenter, softmax

    stems = _write_images(tmp_path / "images")
    cache = tmp_path / "soft"
    settings = build_cache(tiny_model, tmp_path / "images", stems[:1], cache, views="flips", tile_scale=0.5)
    first = (cache / "000.npy").stat().st_mtime_ns
    build_cache(tiny_model, tmp_path / "images", stems, cache, views="flips", tile_scale=0.5)  # resumes
    assert (cache / "000.npy").stat().st_mtime_ns == first and not list(cache.glob(".*"))
    stored, maps = load_cache(cache, stems, settings)
    assert stored == json.loads((cache / "teacher.json").read_text()) == settings and settings["views"] == "flips"
    # the teacher's own probabilities at the 1/4 resolution of the image scaled by 0.5 (150x100 -> 38x25)
    seg = Segmenter.from_path(tiny_model, threads=1, policy="tile", tile_scale=0.5, views="flips")
    img = read_image(tmp_path / "images" / "001.jpg")
    probs = softmax(seg.logits(img, seg.plan(300, 200)))
    assert maps[1].shape == (25, 38, NUM_CLASSES) and maps[1].dtype == np.uint8
    assert np.abs(maps[1].astype(np.float32) / 255 - probs.transpose(1, 2, 0)).max() <= 0.5 / 255 + 1e-6
    with pytest.raises(ValueError, match="holds soft targets of"):
        load_cache(cache, stems, {**settings, "views": "d8"})
    with pytest.raises(ValueError, match="holds soft targets of"):
        build_cache(tiny_model, tmp_path / "images", stems, cache, views="none", tile_scale=0.5)
    with pytest.raises(FileNotFoundError, match="no soft targets for 1 images"):
        load_cache(cache, [*stems, "404"])
    assert load_cache(cache, ["404", "000"], missing_ok=True)[1][0] is None
    with pytest.raises(FileNotFoundError, match="teacher.json"):
        load_cache(tmp_path / "images", stems)


def _blocks(h: int, w: int, cell: int) -> np.ndarray:
    yy, xx = np.mgrid[0:h, 0:w]
    return ((yy // cell) * 7 + (xx // cell) * 3) % 20 + 1  # classes 1..20 in blocks


@pytest.mark.parametrize("kw", [{}, {"mosaic_prob": 1.0}])
def test_soft_maps_are_warped_with_their_crop_onto_the_logit_grid(kw):
    """A soft map that is the one-hot of the label at 1/5 of the image's resolution, sampled with the crop's
    rotation, scale, flip and (k x k) mosaic: its argmax at each 1/4-resolution cell is the label at that cell's
    centre, but at block borders."""
    labels = [_blocks(500, 750, 60).astype(np.uint8) for _ in range(3)]
    images = [np.repeat(lab[..., None], 3, axis=2) * 10 for lab in labels]
    soft = [np.eye(NUM_CLASSES, dtype=np.uint8)[cv2.resize(lab, (150, 100), interpolation=cv2.INTER_NEAREST)] * 255
            for lab in labels]
    cfg = AugmentConfig(crop=128, working_box=(384, 256), rare_prob=0.0, **kw)
    sampler = CropSampler(images, labels, cfg, seed=4, soft=soft)
    agree, covered = [], []
    for _ in range(12):
        _, lab, crop_soft = sampler.sample()
        assert crop_soft.shape == (32, 32, NUM_CLASSES)
        centres = lab[1::4, 1::4]
        valid = (centres != 255) & (crop_soft.sum(-1) >= 128)
        agree.append((crop_soft.argmax(-1) == centres)[valid].mean())
        covered.append(((crop_soft.sum(-1) >= 128) == (centres != 255)).mean())
    assert np.median(agree) > 0.85 and np.median(covered) > 0.9


def test_soft_warp_matrix_maps_pixel_centres():
    m = np.array([[1.0, 0, 0], [0, 1.0, 0]])  # the crop is the image itself
    a = soft_warp_matrix(m, (400, 400), (100, 100))  # soft pixel = 4 image pixels = 1 logit cell
    assert np.allclose(a, [[1, 0, 0], [0, 1, 0]])
    b = soft_warp_matrix(m, (400, 400), (200, 200))  # soft pixel s centre (2s + 0.5) -> cell (2s - 1) / 4 ...
    assert np.allclose(b @ [0, 0, 1], [(0.5 - 1.5) / 4] * 2)


def test_hard_negative_mosaic_crops_centre_on_trees_and_roofs():
    lab = np.ones((200, 300), np.uint8)
    lab[20:40, 250:280] = 19  # a small tree
    lab[150:170, 10:40] = 9  # a small roof
    labels, images = [lab] * 3, [np.repeat(lab[..., None], 3, axis=2) * 10] * 3

    def centre_classes(negative_prob: float) -> np.ndarray:
        cfg = AugmentConfig(crop=32, rare_prob=0.0, mosaic_prob=1.0, negative_prob=negative_prob,
                            scale_range=(1.0, 1.0), free_rotation_prob=0.0)
        sampler = CropSampler(images, labels, cfg, seed=5)
        return np.array([sampler.sample()[1][16, 16] for _ in range(60)])

    hard = centre_classes(1.0)
    assert np.isin(hard, (9, 19)).mean() > 0.8 and {9, 19} <= set(hard.tolist())
    assert np.isin(centre_classes(0.0), (9, 19)).mean() < 0.2


def test_distilled_run_logs_the_kd_loss_and_its_card_names_the_teacher(tmp_path, tiny_model):
    from app.training.export import export_checkpoint
    from app.training.train import TrainConfig, train

    sdd = need_shared(SDD)
    stems = (sdd / "train.txt").read_text().split()[:2]
    (tmp_path / "train.txt").write_text("\n".join(stems))
    (tmp_path / "val.txt").write_text((sdd / "val.txt").read_text().split()[0])
    build_cache(tiny_model, sdd / "images", stems[:1], tmp_path / "soft", views="none", policy="downscale")
    cfg = TrainConfig(data_root=str(sdd), train_split=str(tmp_path / "train.txt"),
                      val_split=str(tmp_path / "val.txt"), out_dir=str(tmp_path / "run"), crop=96, batch=2,
                      input_w=192, input_h=128, epochs=2, max_minutes=None, lr=2e-3, warmup_iters=1, threads=1,
                      rare_prob=0.0, soft_targets=str(tmp_path / "soft"), kd_weight=0.5, negative_prob=0.5,
                      mosaic_prob=0.5)
    first = train(cfg)  # one of the two images is cached: it distils, the other trains on labels alone
    ck = torch.load(tmp_path / "run" / "last.pt", weights_only=False)
    assert len(ck["state"]["kd_losses"]) == first["iterations"] == 8 and max(ck["state"]["kd_losses"]) > 0
    assert "1 of 2 images not cached yet" in (tmp_path / "run" / "train.log").read_text()
    card, _ = export_checkpoint(tmp_path / "run" / "best.pt", tmp_path / "m.onnx", "kd", "0", [])
    kd = card.extra["training"]["distillation"]
    assert kd["teacher"]["model"] == "tiny.onnx" and kd["kd_weight"] == 0.5
    assert card.extra["training"]["negative_prob"] == 0.5
