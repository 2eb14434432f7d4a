"""``groundrisk retrain``: fine-tune the active model on accepted labels (plus the base training set when
it is there), evaluate old and new on the same images, register the new model as a (not yet active) version.

Accepted labels are written as lossless PNG pairs under ``out_dir/corrections``; training starts from the
active model's ONNX weights (``TrainConfig.init_from``); the result is exported to ONNX with a card.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from sqlalchemy.orm import Session

from app.imaging import decode_image
from app.ml.model_card import ARCHITECTURES, load_card, write_card
from app.ml.segmenter import Segmenter
from app.risk.metrics import confusion_matrix, fold_confusion, summarize
from app.risk.tables import default_table
from app.risk.taxonomy import NUM_CLASSES, NUM_LEVELS
from app.services import labels as label_service
from app.services import model_versions
from app.services.errors import Invalid
from app.services.previews import EXTENSIONS
from app.storage import Storage


@dataclass
class RetrainOptions:
    out_dir: Path
    data_root: str = "../shared/data/sdd"  # the base set, used when its split files exist
    epochs: int = 2
    max_minutes: float = 30.0
    input_w: int | None = None  # default: the active model's card
    input_h: int | None = None
    crop: int = 384
    batch: int = 4
    limit_base: int | None = None  # only the first N base train/val images
    threads: int | None = None
    flight_id: int | None = None


def _metrics(seg: Segmenter, pairs: list[tuple[np.ndarray, np.ndarray]]) -> dict:
    cm = np.zeros((NUM_CLASSES, NUM_CLASSES), np.int64)
    for image, label in pairs:
        cm += confusion_matrix(label, seg.predict(image).class_ids, NUM_CLASSES)
    classes, risk = summarize(cm), summarize(fold_confusion(cm, default_table().levels, NUM_LEVELS))
    return {"class_miou": classes["miou"], "class_iou": classes["per_class_iou"], "risk_miou": risk["miou"],
            "level_iou": risk["per_class_iou"], "pixels": int(cm.sum())}


def _base_val(opts: RetrainOptions) -> list[tuple[np.ndarray, np.ndarray]]:
    from app.training.dataset import load_pairs, read_split

    root = Path(opts.data_root)
    if not (root / "val.txt").exists():
        return []
    images, labels = load_pairs(root, read_split(root, root / "val.txt")[: opts.limit_base])
    return list(zip(images, labels))


def retrain(session: Session, storage: Storage, opts: RetrainOptions, *, actor: str) -> dict:
    """Run the whole retraining; returns {"model_version": id, "metrics": before/after, ...}."""
    from app.training.export import build_card, export_onnx, load_checkpoint
    from app.training.train import TrainConfig, train

    base = model_versions.active(session)
    if base is None:
        raise Invalid("no active model version to fine-tune")
    card = load_card(base.path)
    if card.architecture not in ARCHITECTURES:
        raise Invalid(f"model {card.name} has architecture {card.architecture!r}, which cannot be fine-tuned "
                      f"(trainable: {', '.join(ARCHITECTURES)})")
    rows = label_service.accepted(session, opts.flight_id)
    if not rows:
        raise Invalid("no accepted labels to train on")
    out = Path(opts.out_dir)
    corr = out / "corrections"
    (corr / "images").mkdir(parents=True, exist_ok=True)
    (corr / "labels").mkdir(parents=True, exist_ok=True)
    pairs, corrected = [], []
    for row in rows:
        media = row.media
        rgb = decode_image(storage.read("image", media.sha256, EXTENSIONS[media.mime]), media.filename,
                           max_pixels=media.width * media.height + 1)
        ids = label_service.read_mask(storage, row.mask_sha256)
        img_path, lab_path = corr / "images" / f"{media.id}.png", corr / "labels" / f"{media.id}.png"
        cv2.imwrite(str(img_path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        cv2.imwrite(str(lab_path), ids)
        pairs.append((str(img_path), str(lab_path)))
        corrected.append((rgb, ids))
    w, h = opts.input_w or card.input_width, opts.input_h or card.input_height
    cfg = TrainConfig(data_root=opts.data_root, out_dir=str(out / "run"), arch=card.architecture, pretrained=False,
                      input_w=w, input_h=h, crop=min(opts.crop, w, h), batch=opts.batch, epochs=opts.epochs,
                      max_minutes=opts.max_minutes, threads=opts.threads, bf16=False, limit_train=opts.limit_base,
                      limit_val=opts.limit_base, extra_train=pairs, init_from=base.path, warmup_iters=5)
    t0 = time.monotonic()
    summary = train(cfg)
    model, _ = load_checkpoint(out / "run" / "best.pt")
    version = f"{card.version}+ft{len(model_versions.list_all(session))}"
    onnx_path = export_onnx(model, out / f"{card.name}-{version}.onnx", h, w)
    with_base = (Path(opts.data_root) / "train.txt").exists()
    training = {"data": "accepted labels" + (f" + base set {opts.data_root}" if with_base else ""),
                "labels": [{"label_id": r.id, "media_id": r.media_id, "version": r.version} for r in rows],
                "parent_sha256": base.sha256, "epochs": summary["epochs"], "iterations": summary["iterations"],
                "train_images": summary["train_images"], "val_images": summary["val_images"]}
    new_card = build_card(onnx_path, card.architecture, card.name, version, w, h, training=training)
    write_card(new_card, onnx_path)
    old_seg = Segmenter.from_path(base.path, threads=opts.threads)
    new_seg = Segmenter.from_path(onnx_path, threads=opts.threads)
    val = _base_val(opts)
    metrics = {"corrected": {"before": _metrics(old_seg, corrected), "after": _metrics(new_seg, corrected)},
               "validation": ({"before": _metrics(old_seg, val), "after": _metrics(new_seg, val), "images": len(val)}
                              if val else None),
               "training": training, "minutes": round((time.monotonic() - t0) / 60, 2)}
    row = model_versions.register(session, new_card, onnx_path, source="retrain", parent_id=base.id, metrics=metrics,
                                  actor=actor)
    (out / "retrain.json").write_text(json.dumps({"model_version": row.id, **metrics}, indent=1))
    return {"model_version": row.id, "onnx": str(onnx_path), "sha256": new_card.sha256, "metrics": metrics}


def format_comparison(metrics: dict) -> str:
    """Before/after per-level and per-class IoU as a text table."""
    from app.risk.taxonomy import CLASS_NAMES

    lines = []
    for name in ("corrected", "validation"):
        m = metrics.get(name)
        if not m:
            continue
        b, a = m["before"], m["after"]
        lines.append(f"{name}: class mIoU {_f(b['class_miou'])} -> {_f(a['class_miou'])}, "
                     f"risk mIoU {_f(b['risk_miou'])} -> {_f(a['risk_miou'])}")
        lines += [f"  level {i}: {_f(x)} -> {_f(y)}" for i, (x, y) in enumerate(zip(b["level_iou"], a["level_iou"]))]
        lines += [f"  {CLASS_NAMES[i]:<14} {_f(x)} -> {_f(y)}" for i, (x, y) in
                  enumerate(zip(b["class_iou"], a["class_iou"])) if x is not None or y is not None]
    return "\n".join(lines)


def _f(x: float | None) -> str:
    return "  –  " if x is None else f"{x:.3f}"
