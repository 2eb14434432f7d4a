"""The training loop behind ``groundrisk train``: bf16 autocast, time-budgeted poly schedule,
weighted cross-entropy + Dice, optional exponential moving average of the weights, per-epoch validation,
resumable checkpoints and a log file. Tensors run channels-last (the same arithmetic; oneDNN's convolutions
are ~1.25x faster that way on a 2-core AVX2 CPU, measured per training step of batch 8).

Checkpoints in ``out_dir``: ``last.pt`` (written every epoch and every few minutes, atomically) and
``best.pt`` (best validation class mIoU; with ``ema`` the averaged weights are the ones validated and kept).
``resume=True`` continues from ``last.pt`` with the same optimiser state, sampler RNG, weight average and
elapsed time, so a killed run loses at most a few minutes.

Distillation (``soft_targets``: a cache of :mod:`app.training.distill`): the loss adds ``kd_weight`` x the
KL divergence from the teacher's soft map at ``kd_temperature``, on the student's 1/4-resolution logits. A
cache still being built may lack images: they train on the ground truth alone (an all-zero map, which the
KD loss leaves out) until a later epoch finds their maps.

``train(cfg, progress=...)`` reports to a caller (a retrain job): the callback gets the fraction done and a short
stage text after the first iteration and then at most every :data:`PROGRESS_EVERY_S` seconds; when it returns
true the run writes ``last.pt`` and raises :class:`Stopped` (a cancel, or a shutdown to resume from later).
"""

from __future__ import annotations

import json
import logging
import os
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from app.ml.architectures import build_model
from app.ml.model_card import card_path_for, load_card
from app.ml.processing import IMAGENET_MEAN, IMAGENET_STD, fit_size, resize_image
from app.risk.metrics import confusion_matrix, fold_confusion, summarize
from app.risk.tables import default_table
from app.risk.taxonomy import IGNORE_INDEX, NUM_CLASSES, NUM_LEVELS
from app.training.dataset import (
    AugmentConfig,
    CropSampler,
    MixedSampler,
    class_frequencies,
    class_weights,
    load_pairs,
    read_split,
)
from app.training.deepen import deepen
from app.training.distill import kd_loss, load_cache
from app.training.neon import NeonCrops, WithNegatives, level5_classes, neon_images, no_person_loss

log = logging.getLogger("groundrisk.train")

PROGRESS_EVERY_S = 2.0
"""Seconds between two calls of ``train``'s progress callback."""
Progress = Callable[[float, str], bool | None]
"""``progress(fraction_done, stage)``; a true answer stops the run (:class:`Stopped`)."""


class Stopped(Exception):
    """:func:`train` stopped because its progress callback asked it to; ``last.pt`` holds the run so far."""


@dataclass
class TrainConfig:
    data_root: str = "../shared/data/sdd"
    train_split: str | None = None  # default data_root/train.txt
    val_split: str | None = None  # default data_root/val.txt
    out_dir: str = "runs/train"
    arch: str = "lite0-segformer"
    pretrained: bool | str = True  # True: ImageNet encoder (lite0); a path: local HF checkpoint (mit-*)
    input_w: int = 768  # working size of a whole 3:2 image (landscape); crops are taken at this scale
    input_h: int = 512
    crop: int = 384
    batch: int = 8
    lr: float = 6e-4
    weight_decay: float = 0.01
    warmup_iters: int = 50
    epochs: int | None = None  # None: run until max_minutes
    max_minutes: float | None = 60.0
    samples_per_image: int = 4  # the paper's x4 augmentation: an epoch is 4 crops per training image
    dice_weight: float = 0.5
    class_weight_power: float = 0.5
    rare_prob: float = 0.6
    mosaic_prob: float = 0.0  # altitude augmentation: share of crops from k x k mosaics (dataset.py)
    threads: int | None = None
    bf16: bool = True
    seed: int = 0
    limit_train: int | None = None  # use only the first N training images (smoke tests)
    limit_val: int | None = None
    resume: bool = False
    # fine-tuning (groundrisk retrain): more (image, id label) file pairs to train on, added to the split's
    # (the split files may then be absent: the extras alone train, and validate); initial weights from an
    # ONNX file's initializers (its card's architecture ``arch``, or a shallower Lite deepened into it: start_model)
    extra_train: list[tuple[str, str]] = field(default_factory=list)
    init_from: str | None = None
    # keep every BatchNorm layer's running statistics as loaded (its layers in eval mode while the rest trains):
    # a fine-tune on a few images in batches of 4 would otherwise re-estimate them from those batches
    freeze_bn: bool = False
    # train the decode head only: the encoder's weights and BatchNorm statistics stay as loaded (a fine-tune on a
    # few corrections then cannot drift the features every class depends on; each step also skips the
    # encoder's backward pass)
    freeze_encoder: bool = False
    # exponential moving average of the weights (and BatchNorm statistics), decay per iteration; 0: off. The
    # average is what validation measures and best.pt holds; the raw weights are validated beside it (logged)
    ema: float = 0.0
    # replay for a fine-tune: an epoch is ``samples_per_image`` crops of each extra image plus as many crops as
    # this many split images would give, the latter drawn from all of the split's images (MixedSampler); the
    # extras keep their share of the batches and the epoch its length however large the split. None: an epoch
    # is every image, extras and split alike, ``samples_per_image`` times
    base_per_epoch: int | None = None
    # distillation: a soft-target cache directory (app.training.distill) holding every training image's map
    soft_targets: str | None = None
    kd_weight: float = 1.0
    kd_temperature: float = 1.0
    # hard negatives: share of the mosaic crops centred on trees, roofs and vegetation (dataset.HARD_NEGATIVES)
    negative_prob: float = 0.0
    # NEON tree-crown crops (app.training.neon) as "no person here" negatives: the share of a batch's samples that
    # are such crops, the weight of their loss, and the reference GSD (cm/px) the product scales 10 cm/px by
    # (None: the start model's card, ``init_from``)
    neon_negatives: float = 0.0
    neon_weight: float = 1.0
    neon_reference_cm: float | None = None
    neon_images: list[str] | None = None  # the wheel's NEON images to train on (None: all); the rest are held out

    def splits(self) -> tuple[Path, Path]:
        root = Path(self.data_root)
        return Path(self.train_split or root / "train.txt"), Path(self.val_split or root / "val.txt")


def _to_tensor(batch: np.ndarray) -> torch.Tensor:
    """(B, H, W, 3) uint8 -> normalised (B, 3, H, W) float32."""
    x = torch.from_numpy(batch).permute(0, 3, 1, 2).float()
    mean = torch.from_numpy(IMAGENET_MEAN).view(1, 3, 1, 1)
    std = torch.from_numpy(IMAGENET_STD).view(1, 3, 1, 1)
    return ((x - mean) / std).contiguous(memory_format=torch.channels_last)


def dice_loss(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Soft Dice over the classes present in ``target`` (ignore pixels masked out)."""
    valid = target != IGNORE_INDEX
    prob = logits.float().softmax(1) * valid[:, None]
    onehot = F.one_hot(torch.where(valid, target, 0), NUM_CLASSES).permute(0, 3, 1, 2).float() * valid[:, None]
    inter = (prob * onehot).sum((0, 2, 3))
    denom = prob.sum((0, 2, 3)) + onehot.sum((0, 2, 3))
    present = onehot.sum((0, 2, 3)) > 0
    dice = (2 * inter + 1) / (denom + 1)
    return (1 - dice[present]).mean() if present.any() else logits.sum() * 0


def predict_logits(model: torch.nn.Module, image: np.ndarray, width: int, height: int, bf16: bool) -> torch.Tensor:
    """Whole-image forward at (width, height) -> (C, height, width) float logits (upsampled)."""
    x = _to_tensor(resize_image(image, width, height)[None])
    with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
        out = model(x)
    return F.interpolate(out.float(), size=(height, width), mode="bilinear", align_corners=False)[0]


def train_mode(model: torch.nn.Module, freeze_bn: bool = False, freeze_encoder: bool = False) -> torch.nn.Module:
    """``model.train()``; with ``freeze_bn`` its BatchNorm layers stay in eval mode (running statistics kept,
    normalised with them), while their scale and shift still learn; with ``freeze_encoder`` only the decode
    head is in train mode and has trainable parameters (the encoder is in eval mode, its parameters frozen)."""
    model.train(not freeze_encoder)
    if freeze_encoder:
        model.requires_grad_(False)
        model.decoder().train().requires_grad_(True)
    if freeze_bn:
        for m in model.modules():
            if isinstance(m, torch.nn.modules.batchnorm._BatchNorm):
                m.eval()
    return model


def validate(model, images, labels, cfg: TrainConfig) -> dict:
    """Class and risk metrics at the working resolution (labels resized with nearest neighbour); leaves
    ``model`` in eval mode."""
    import cv2

    model.eval()
    cm = np.zeros((NUM_CLASSES, NUM_CLASSES), dtype=np.int64)
    for img, lab in zip(images, labels):
        w, h = fit_size(img.shape[1], img.shape[0], cfg.input_w, cfg.input_h)
        pred = predict_logits(model, img, w, h, cfg.bf16).argmax(0).numpy()
        cm += confusion_matrix(cv2.resize(lab, (w, h), interpolation=cv2.INTER_NEAREST), pred, NUM_CLASSES)
    risk = fold_confusion(cm, default_table().levels, NUM_LEVELS)
    return {"classes": summarize(cm), "risk": {**summarize(risk), "confusion": risk.tolist()}, "confusion": cm.tolist()}


class WeightAverage:
    """An exponential moving average of a model's state (parameters and BatchNorm buffers).

    The effective decay ramps up as ``min(decay, (1 + n) / (10 + n))`` over the first updates, so an average
    started from a fresh decode head is not dominated by its random start."""

    def __init__(self, model: torch.nn.Module, decay: float):
        import copy

        self.decay, self.updates = decay, 0
        self.model = copy.deepcopy(model).eval().requires_grad_(False)

    @torch.no_grad()
    def update(self, model: torch.nn.Module) -> None:
        self.updates += 1
        d = min(self.decay, (1 + self.updates) / (10 + self.updates))
        for avg, cur in zip(self.model.state_dict().values(), model.state_dict().values()):
            if avg.dtype.is_floating_point:
                avg.mul_(d).add_(cur.detach(), alpha=1 - d)
            else:
                avg.copy_(cur)

    def state(self) -> dict:
        return {"model": self.model.state_dict(), "updates": self.updates}

    def load(self, state: dict) -> None:
        self.model.load_state_dict(state["model"])
        self.updates = state["updates"]


def load_pair_files(pairs: list[tuple[str, str]]) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """RGB images and id labels from explicit (image path, label path) pairs."""
    import cv2

    images, labels = [], []
    for img_path, lab_path in pairs:
        img = cv2.imread(str(img_path), cv2.IMREAD_COLOR)
        lab = cv2.imread(str(lab_path), cv2.IMREAD_UNCHANGED)
        if img is None or lab is None or lab.shape != img.shape[:2]:
            raise ValueError(f"unreadable or mismatched pair {img_path} / {lab_path}")
        images.append(cv2.cvtColor(img, cv2.COLOR_BGR2RGB))
        labels.append(lab)
    return images, labels


def _onnx_weights(model: torch.nn.Module, onnx_path: str) -> dict:
    """The initializers of an exported model as numpy arrays, checked to hold every entry of ``model``'s state
    but BatchNorm's batch counters."""
    from app.ml.backends import onnx_state_dict

    weights = onnx_state_dict(onnx_path)
    missing = [k for k in model.state_dict() if k not in weights and not k.endswith("num_batches_tracked")]
    if missing:
        raise ValueError(f"{onnx_path}: ONNX initializers lack {len(missing)} parameters, e.g. {missing[0]}")
    return weights


def init_from_onnx(model: torch.nn.Module, onnx_path: str) -> None:
    """Load the weights of an exported model (its ONNX initializers) into ``model``."""
    weights = _onnx_weights(model, onnx_path)
    model.load_state_dict({k: torch.from_numpy(weights[k].copy()) if k in weights else v
                           for k, v in model.state_dict().items()})


def blend_with_start(model: torch.nn.Module, onnx_path: str, keep: float) -> torch.nn.Module:
    """``model`` with each weight (and BatchNorm statistic) replaced by ``keep * start + (1 - keep) * tuned``,
    the start being the exported model ``model`` was fine-tuned from (:func:`init_from_onnx`'s file): a
    weight-space ensemble of the two (WiSE-FT, Wortsman et al. 2022), which keeps part of what the start knew
    about everything the few fine-tuning images lack. ``keep`` 0 is the fine-tuned model, 1 the start. The
    model is changed in place and returned; integer buffers (BatchNorm's batch counters) stay the tuned ones."""
    if not 0.0 <= keep <= 1.0:
        raise ValueError(f"keep must be within [0, 1], got {keep}")
    start = _onnx_weights(model, onnx_path)
    model.load_state_dict({k: keep * torch.from_numpy(start[k].copy()).to(v.dtype) + (1 - keep) * v
                           if v.is_floating_point() else v for k, v in model.state_dict().items()})
    return model


def start_architecture(init_from: str) -> str | None:
    """The architecture of the exported model ``init_from`` (its card's), None without a card."""
    return load_card(init_from, verify=False).architecture if card_path_for(init_from).is_file() else None


def start_model(cfg: TrainConfig) -> torch.nn.Module:
    """The network to train: ``cfg.arch`` from ImageNet (``cfg.pretrained``), or loaded from ``cfg.init_from``:
    its weights as they are when its card names ``cfg.arch`` (or it has no card), else deepened from the
    shallower Lite it names (:mod:`app.training.deepen`: ``cfg.arch``'s ImageNet weights only in the added
    blocks, which start as the identity)."""
    source_arch = start_architecture(cfg.init_from) if cfg.init_from else None
    if source_arch is None or source_arch == cfg.arch:
        model = build_model(cfg.arch, NUM_CLASSES, cfg.pretrained and not cfg.init_from)
        if cfg.init_from:
            init_from_onnx(model, cfg.init_from)
        return model
    source = build_model(source_arch, NUM_CLASSES, pretrained=False)
    init_from_onnx(source, cfg.init_from)
    model = build_model(cfg.arch, NUM_CLASSES, cfg.pretrained)
    done = deepen(model, source)
    log.info("deepened %s (%s) into %s: blocks %s added as the identity", cfg.init_from, source_arch, cfg.arch,
             done["added"])
    return model


def start_class_weights(init_from: str | None) -> list[float] | None:
    """The loss weights the model in ``init_from`` was trained with (its card's ``training.class_weights``).

    A fine-tune keeps them: weights recomputed from a few corrections and a small base set would move the
    loss towards the classes those images happen to lack (on 16 base + 5 corrected SDD images, person 1.0 ->
    1.7, car 1.1 -> 1.7), and the model with it, away from what it was trained to balance."""
    if not init_from or not card_path_for(init_from).is_file():
        return None
    weights = load_card(init_from, verify=False).extra.get("training", {}).get("class_weights")
    return [float(w) for w in weights] if weights and len(weights) == NUM_CLASSES else None


def _soft_maps(cache: str, stems: list[str], labels: list[np.ndarray]) -> tuple[dict, list[np.ndarray]]:
    """A cache's teacher and soft maps of ``stems``; an image not yet cached gets an all-zero map (no KD)."""
    teacher, maps = load_cache(cache, stems, missing_ok=True)
    missing = sum(m is None for m in maps)
    if missing:
        log.info("soft targets: %d of %d images not cached yet (ground truth only until found)", missing, len(maps))
    return teacher, [np.zeros((lab.shape[0] // 4, lab.shape[1] // 4, NUM_CLASSES), np.uint8) if m is None else m
                     for m, lab in zip(maps, labels)]


def _with_neon(sampler, cfg: TrainConfig) -> tuple[WithNegatives, dict]:
    """``sampler`` with NEON crops mixed in (``cfg.neon_negatives``), and the record of them for the card."""
    reference = cfg.neon_reference_cm
    if reference is None:
        gsd = load_card(cfg.init_from, verify=False).extra.get("gsd") if cfg.init_from and \
            card_path_for(cfg.init_from).is_file() else None
        if not gsd:
            raise ValueError("NEON negatives need a reference GSD: --init-from a model whose card has one")
        reference = float(gsd["reference_cm_per_px"])
    images, record = neon_images(names=cfg.neon_images)
    crops = NeonCrops(images, record["gsd_m"], reference, cfg.crop, (cfg.input_w, cfg.input_h))
    record = {**record, "share": cfg.neon_negatives, "weight": cfg.neon_weight, "reference_cm_per_px": reference,
              "scales": [[round(a, 3), round(b, 3)] for a, b in crops.scales],
              "loss": "mean over logit cells of -log(1 - P(level-5 classes)); labels all ignore"}
    return WithNegatives(sampler, crops, cfg.neon_negatives), record


def _save(obj: dict, path: Path) -> None:
    tmp = path.with_suffix(".tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)


def _progress(it: int, total: int | None, loss: float, ips: float, eta_s: float | None, epoch: int) -> None:
    if not sys.stderr.isatty():
        return
    frac = f"{it}/{total}" if total else str(it)
    eta = f"{eta_s / 60:5.1f} min" if eta_s is not None else "?"
    sys.stderr.write(f"\r  epoch {epoch}  iter {frac}  loss {loss:.3f}  {ips:.1f} img/s  ETA {eta}   ")
    sys.stderr.flush()


def train(cfg: TrainConfig, progress: Progress | None = None) -> dict:
    """Run (or resume) a training run; returns the summary also written to ``out_dir/summary.json``.
    ``progress``: called with the fraction done and a stage text (module docstring); true: stop."""
    out = Path(cfg.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    handler = logging.FileHandler(out / "train.log")
    handler.setFormatter(logging.Formatter("%(asctime)s %(message)s"))
    log.addHandler(handler)
    log.setLevel(logging.INFO)
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    try:
        return _train(cfg, out, progress)
    finally:
        log.removeHandler(handler)
        handler.close()


def _train(cfg: TrainConfig, out: Path, report: Progress | None) -> dict:
    train_file, val_file = cfg.splits()
    root = Path(cfg.data_root)
    optional = bool(cfg.extra_train)
    train_stems = read_split(root, train_file)[: cfg.limit_train] if train_file.exists() or not optional else []
    val_stems = read_split(root, val_file)[: cfg.limit_val] if val_file.exists() or not optional else []
    if set(train_stems) & set(val_stems):
        raise ValueError("train and validation splits overlap")
    split_images, split_labels = load_pairs(root, train_stems)
    extra_images, extra_labels = load_pair_files(cfg.extra_train)
    images, labels = split_images + extra_images, split_labels + extra_labels
    val_images, val_labels = load_pairs(root, val_stems) if val_stems else (extra_images, extra_labels)
    if not images:
        raise ValueError("no training images")
    log.info("train %d images, val %d images, arch %s", len(images), len(val_images), cfg.arch)
    teacher, soft = None, None
    if cfg.soft_targets:
        if extra_images or cfg.base_per_epoch is not None:
            raise ValueError("distillation trains on the split's images only (no extra images, no replay)")
        teacher, soft = _soft_maps(cfg.soft_targets, train_stems, labels)
        log.info("distilling %s (views %s, %s x%s), kd weight %g, T %g", teacher["model"], teacher["views"],
                 teacher["policy"], teacher["tile_scale"], cfg.kd_weight, cfg.kd_temperature)

    kept = start_class_weights(cfg.init_from)
    weight_list = kept or class_weights(class_frequencies(labels), cfg.class_weight_power).tolist()
    log.info("class weights: %s", "the start model's (its card)" if kept else "from the training labels")
    weights = torch.tensor(weight_list, dtype=torch.float32)
    aug = AugmentConfig(crop=cfg.crop, working_box=(cfg.input_w, cfg.input_h), rare_prob=cfg.rare_prob,
                        mosaic_prob=cfg.mosaic_prob, negative_prob=cfg.negative_prob)
    if cfg.base_per_epoch is None:
        sampler, epoch_images = CropSampler(images, labels, aug, seed=cfg.seed, soft=soft), len(images)
    else:
        epoch_images = len(extra_images) + min(cfg.base_per_epoch, len(split_images))
        if not epoch_images:
            raise ValueError("base_per_epoch 0 and no extra images: an epoch of nothing")
        sampler = MixedSampler((split_images, split_labels), (extra_images, extra_labels),
                               len(extra_images) / epoch_images, aug, seed=cfg.seed)
    neon = None
    if cfg.neon_negatives:
        sampler, neon = _with_neon(sampler, cfg)
        log.info("NEON negatives: %.0f %% of samples from %s, weight %g, scales %s", 100 * cfg.neon_negatives,
                 ", ".join(neon["names"]), cfg.neon_weight, neon["scales"])
    person = level5_classes(default_table().levels)
    model = start_model(cfg)
    model = model.to(memory_format=torch.channels_last)
    train_mode(model, cfg.freeze_bn, cfg.freeze_encoder)
    average = WeightAverage(model, cfg.ema) if cfg.ema else None
    trainable = [p for p in model.parameters() if p.requires_grad]
    opt = torch.optim.AdamW(trainable, lr=cfg.lr, weight_decay=cfg.weight_decay)

    iters_per_epoch = max(1, cfg.samples_per_image * epoch_images // cfg.batch)
    total_iters = cfg.epochs * iters_per_epoch if cfg.epochs else None
    budget_s = cfg.max_minutes * 60 if cfg.max_minutes else None
    if total_iters is None and budget_s is None:
        raise ValueError("give epochs or max_minutes")
    state = {"iter": 0, "epoch": 0, "elapsed_s": 0.0, "best_miou": -1.0, "history": [], "losses": [],
             "class_weights": weight_list, "teacher": teacher, "kd_losses": [], "neon": neon, "neon_losses": []}
    last = out / "last.pt"
    if cfg.resume and last.exists():
        ck = torch.load(last, weights_only=False)
        model.load_state_dict(ck["model"])
        opt.load_state_dict(ck["optimizer"])
        sampler.rng.bit_generator.state = ck["rng"]
        # checkpoints from before per-iteration losses / recorded class weights lack the keys
        state = {"losses": [], "class_weights": weight_list, "teacher": teacher, "kd_losses": [], "neon": neon,
                 "neon_losses": [], **ck["state"]}
        if average is not None:
            if "ema" not in ck:
                raise ValueError(f"{last} was written without a weight average: resume without --ema")
            average.load(ck["ema"])
        log.info("resumed at iter %d (epoch %d, %.1f min)", state["iter"], state["epoch"], state["elapsed_s"] / 60)
        if neon != state["neon"]:  # NEON settings changed at the resume: the card keeps the earlier ones too
            log.info("NEON negatives changed at iter %d: %s", state["iter"], json.dumps(
                {k: (neon or {}).get(k) for k in ("share", "weight", "names")}))
            state["neon"] = {**(neon or {}), "from_iter": state["iter"], "before": state["neon"]}

    def checkpoint(path: Path, weights: torch.nn.Module | None = None) -> None:
        """``weights``: the model whose state goes under "model" (best.pt keeps the validated one)."""
        ck = {"model": (model if weights is None else weights).state_dict(), "optimizer": opt.state_dict(),
              "rng": sampler.rng.bit_generator.state, "state": state, "config": asdict(cfg)}
        if average is not None:
            ck["ema"] = average.state()
        _save(ck, path)

    def progress() -> float:
        p = [state["iter"] / total_iters] if total_iters else []
        if budget_s:
            p.append(state["elapsed_s"] / budget_s)
        return max(p)

    t_last, t_ckpt, loss_ema, t_report = time.monotonic(), time.monotonic(), None, None
    while progress() < 1.0:
        frac = progress()
        lr = cfg.lr * min(1.0, (state["iter"] + 1) / cfg.warmup_iters) * (1 - frac) ** 0.9
        for g in opt.param_groups:
            g["lr"] = lr
        xb, yb, *sb = sampler.batch(cfg.batch)
        on_neon = torch.from_numpy(sb.pop()) if neon is not None else None
        x, y = _to_tensor(xb), torch.from_numpy(yb).long()
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=cfg.bf16):
            quarter = model(x)  # (B, C, crop/4, crop/4)
        logits = F.interpolate(quarter.float(), size=y.shape[-2:], mode="bilinear", align_corners=False)
        loss = F.cross_entropy(logits, y, weight=weights, ignore_index=IGNORE_INDEX)
        if cfg.dice_weight:
            loss = loss + cfg.dice_weight * dice_loss(logits, y)
        if sb:
            kd = kd_loss(quarter, torch.from_numpy(sb[0]), cfg.kd_temperature)
            state["kd_losses"].append(round(kd.item(), 4))
            loss = loss + cfg.kd_weight * kd
        if on_neon is not None and on_neon.any():
            neg = no_person_loss(quarter[on_neon], person)
            state["neon_losses"].append(round(neg.item(), 4))
            loss = loss + cfg.neon_weight * neg
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        if average is not None:
            average.update(model)
        now = time.monotonic()
        state["elapsed_s"] += now - t_last
        step_s, t_last = now - t_last, now
        state["iter"] += 1
        state["losses"].append(round(loss.item(), 4))
        loss_ema = loss.item() if loss_ema is None else 0.95 * loss_ema + 0.05 * loss.item()
        rem = 1 - progress()
        eta = state["elapsed_s"] / max(progress(), 1e-9) * rem if state["iter"] > 5 else None
        _progress(state["iter"], total_iters, loss_ema, cfg.batch / max(step_s, 1e-9), eta, state["epoch"])
        if report is not None and (t_report is None or now - t_report >= PROGRESS_EVERY_S):
            t_report = now
            of = f"/{total_iters}" if total_iters else ""
            if report(min(progress(), 1.0), f"epoch {state['epoch'] + 1} iter {state['iter']}{of} loss {loss_ema:.3f}"):
                checkpoint(last)
                log.info("stopped at iter %d by the caller", state["iter"])
                raise Stopped(f"stopped at iteration {state['iter']}")
        if state["iter"] % 25 == 0:
            kd_text = f" kd {np.mean(state['kd_losses'][-25:]):.4f}" if sb else ""
            if neon is not None and state["neon_losses"]:
                kd_text += f" neon {np.mean(state['neon_losses'][-25:]):.4f}"
            log.info("iter %d loss %.4f%s lr %.2e %.2f img/s elapsed %.1f min", state["iter"], loss_ema, kd_text, lr,
                     cfg.batch / max(step_s, 1e-9), state["elapsed_s"] / 60)
        epoch_done = state["iter"] % iters_per_epoch == 0
        if epoch_done and soft is not None and not all(m.any() for m in soft):
            soft[:] = _soft_maps(cfg.soft_targets, train_stems, labels)[1]  # the sampler holds this list
        if epoch_done or progress() >= 1.0:
            state["epoch"] += int(epoch_done)
            kept = average.model if average is not None else model
            metrics = validate(kept, val_images, val_labels, cfg)
            rec = {"epoch": state["epoch"], "iter": state["iter"], "minutes": round(state["elapsed_s"] / 60, 2),
                   "loss": loss_ema, "class_miou": metrics["classes"]["miou"], "risk_miou": metrics["risk"]["miou"],
                   "acc": metrics["classes"]["acc"]}
            if average is not None:
                raw = validate(model, val_images, val_labels, cfg)
                rec.update(raw_class_miou=raw["classes"]["miou"], raw_risk_miou=raw["risk"]["miou"])
            train_mode(model, cfg.freeze_bn, cfg.freeze_encoder)
            state["history"].append(rec)
            log.info("validation %s", json.dumps(rec))
            if metrics["classes"]["miou"] > state["best_miou"]:
                state["best_miou"] = metrics["classes"]["miou"]
                state["best_metrics"] = metrics
                checkpoint(out / "best.pt", kept)
            checkpoint(last)
            t_ckpt = time.monotonic()
            t_last = time.monotonic()  # validation time is not training time
        elif time.monotonic() - t_ckpt > 300:
            checkpoint(last)
            t_ckpt = t_last = time.monotonic()
    if sys.stderr.isatty():
        sys.stderr.write("\n")
    summary = {"config": asdict(cfg), "iterations": state["iter"], "epochs": state["epoch"],
               "minutes": round(state["elapsed_s"] / 60, 2), "history": state["history"], "losses": state["losses"],
               "best": state.get("best_metrics"), "train_images": len(images), "val_images": len(val_images),
               "class_weights": state["class_weights"]}
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    return summary
