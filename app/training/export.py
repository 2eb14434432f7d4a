"""``groundrisk export``: a training checkpoint -> ONNX (dynamic H/W) + model card, with a parity check.

The export keeps parameter names as ONNX initializer names (no constant folding, BatchNorm kept), so
the torch backend can reload exactly these weights from the ONNX file; ONNX Runtime fuses BatchNorm
into the convolutions itself when it builds its session. Models with a ``factorized_head`` switch
(``LiteSegFormer``) are traced with it on: the same function at a fraction of the cost, and the parity
check then compares the exported graph with the eager model's standard head.
"""

from __future__ import annotations

import platform
import warnings
from dataclasses import replace
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import torch

from app import __version__
from app.ml.architectures import build_model
from app.ml.model_card import ModelCard, sha256_file, write_card
from app.ml.processing import IMAGENET_MEAN, IMAGENET_STD
from app.risk.taxonomy import CLASS_NAMES, NUM_CLASSES
from app.training.dataset import AugmentConfig
from app.training.sdd_scale import card_section

LICENCE = ("Trained on the Semantic Drone Dataset (Graz University of Technology, "
           "www.dronedataset.icg.tugraz.at): non-commercial use only; cite the Semantic Drone Dataset.")


def load_checkpoint(path: str | Path) -> tuple[torch.nn.Module, dict]:
    """Model (eval mode) and the checkpoint dict of a ``best.pt``/``last.pt``."""
    ck = torch.load(path, map_location="cpu", weights_only=False)
    model = build_model(ck["config"]["arch"], NUM_CLASSES, pretrained=False)
    model.load_state_dict(ck["model"])
    return model.eval(), ck


def export_onnx(model: torch.nn.Module, out_path: str | Path, height: int = 512, width: int = 768) -> Path:
    """Write ``model`` as ONNX (opset 17, dynamic batch/height/width) atomically."""
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    tmp = out_path.with_suffix(".tmp.onnx")
    dummy = torch.zeros(1, 3, height, width)
    factorizable = hasattr(model, "factorized_head")
    if factorizable:
        model.factorized_head = True
    with warnings.catch_warnings():  # the TorchScript exporter notes that it skips folding strided slices
        warnings.filterwarnings("ignore", message="Constant folding", category=UserWarning)
        torch.onnx.export(
            model, dummy, str(tmp), input_names=["pixel_values"], output_names=["logits"], opset_version=17,
            dynamic_axes={"pixel_values": {0: "batch", 2: "height", 3: "width"},
                          "logits": {0: "batch", 2: "height4", 3: "width4"}},
            do_constant_folding=False, dynamo=False, training=torch.onnx.TrainingMode.PRESERVE,
        )
    if factorizable:
        model.factorized_head = False
    tmp.replace(out_path)
    return out_path


def parity(model: torch.nn.Module, onnx_path: str | Path, images: list[np.ndarray]) -> dict:
    """Max |logit| difference and argmax agreement between eager torch and ONNX Runtime on ``images``."""
    from app.ml.backends import OnnxBackend
    from app.ml.processing import normalize, pad_to_stride

    ort = OnnxBackend(onnx_path)
    max_diff, agree, total = 0.0, 0, 0
    for img in images:
        x, _ = pad_to_stride(normalize(img, IMAGENET_MEAN, IMAGENET_STD))
        with torch.inference_mode():
            ref = model(torch.from_numpy(x[None])).numpy()[0]
        got = ort.run(x[None])
        max_diff = max(max_diff, float(np.abs(ref - got).max()))
        agree += int((ref.argmax(0) == got.argmax(0)).sum())
        total += ref.shape[1] * ref.shape[2]
    return {"max_abs_logit_diff": max_diff, "argmax_agreement": agree / max(total, 1), "images": len(images)}


def build_card(onnx_path: Path, arch: str, name: str, version: str, input_w: int, input_h: int,
               training: dict | None = None, metrics: dict | None = None) -> ModelCard:
    return ModelCard(
        name=name, version=version, architecture=arch, classes=CLASS_NAMES, input_width=input_w,
        input_height=input_h, mean=tuple(float(v) for v in IMAGENET_MEAN), std=tuple(float(v) for v in IMAGENET_STD),
        onnx_file=onnx_path.name, sha256=sha256_file(onnx_path),
        extra={"licence": LICENCE, "training": training or {}, "metrics": metrics or {},
               "created": datetime.now(UTC).isoformat(timespec="seconds"),
               "exported_with": {"groundrisk": __version__, "torch": torch.__version__,
                                 "hardware": f"{platform.machine()} CPU, {torch.get_num_threads()} threads"}},
    )


def export_checkpoint(checkpoint: str | Path, out_path: str | Path, name: str, version: str,
                      sample_images: list[np.ndarray], metrics: dict | None = None,
                      gsd_estimate: dict | None = None) -> tuple[ModelCard, dict]:
    """Export a checkpoint, check parity on ``sample_images`` and write the card; returns (card, parity).

    ``gsd_estimate`` (:func:`app.training.sdd_scale.estimate`) becomes the card's ``gsd`` section, its
    trained range widened by the mosaics the run trained on.
    """
    model, ck = load_checkpoint(checkpoint)
    cfg, state = ck["config"], ck["state"]
    out_path = export_onnx(model, out_path, cfg["input_h"], cfg["input_w"])
    check = parity(model, out_path, sample_images)
    training = {
        "data": f"Semantic Drone Dataset ({Path(cfg['data_root']).name} copy, 1500x1000)",
        "split": {"train": Path(cfg["train_split"] or "train.txt").name,
                  "val": Path(cfg["val_split"] or "val.txt").name},
        "epochs": state["epoch"], "iterations": state["iter"],
        "minutes": round(state["elapsed_s"] / 60, 1), "history": state["history"],
        "config": {k: cfg[k] for k in ("arch", "input_w", "input_h", "crop", "batch", "lr", "weight_decay",
                                       "dice_weight", "class_weight_power", "rare_prob", "bf16", "seed")},
        "mosaic_prob": cfg.get("mosaic_prob", 0.0),
        "ema": cfg.get("ema", 0.0),  # > 0: the exported weights are that exponential moving average
        "class_weights": state.get("class_weights"),  # the loss weights; a fine-tune from this model keeps them
        "init_from": Path(cfg["init_from"]).name if cfg.get("init_from") else None,  # a fine-tuning stage
        "negative_prob": cfg.get("negative_prob", 0.0),  # share of mosaic crops centred on hard negatives
        # the teacher whose soft targets the run distilled (app.training.distill), None: no distillation
        "distillation": {"teacher": state["teacher"], "kd_weight": cfg["kd_weight"],
                         "kd_temperature": cfg["kd_temperature"]} if state.get("teacher") else None,
        # NEON crops trained as "no person here" (app.training.neon): images, share, weight, licence, attribution
        "neon_negatives": state.get("neon"),
        "parity_torch_vs_onnxruntime": check,
    }
    card = build_card(out_path, cfg["arch"], name, version, cfg["input_w"], cfg["input_h"], training,
                      metrics if metrics is not None else state.get("best_metrics"))
    if gsd_estimate is not None:
        zoom_out = AugmentConfig.mosaic_max_k if cfg.get("mosaic_prob") else 1
        card = replace(card, extra={**card.extra, "gsd": card_section(gsd_estimate, zoom_out)})
    write_card(card, out_path)
    return card, check
