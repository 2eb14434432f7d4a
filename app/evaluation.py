"""``groundrisk evaluate``: run a model over images with id labels and compute the paper's metrics.

Images are matched to labels by file stem (``images/001.jpg`` <-> ``labels/001.png``). Metrics are
computed at the label's resolution from one confusion matrix accumulated over all images, for the 24
classes and, folded through the risk table, for the 6 levels (see :mod:`app.risk.metrics` for the
rule on absent classes).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from app.imaging import ImageError, read_image, read_label
from app.ml.segmenter import Segmenter
from app.risk.metrics import confusion_matrix, fold_confusion, summarize, under_predicted_share
from app.risk.tables import RiskTable
from app.risk.taxonomy import CLASS_NAMES, CLASSES, LEVELS, NUM_CLASSES, NUM_LEVELS

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".tif", ".tiff")


@dataclass
class EvalState:
    confusion: np.ndarray = field(default_factory=lambda: np.zeros((NUM_CLASSES, NUM_CLASSES), dtype=np.int64))
    images: int = 0
    seconds: float = 0.0
    errors: list[str] = field(default_factory=list)


def find_pairs(images_dir: Path, labels_dir: Path, stems: Iterable[str] | None = None) -> list[tuple[Path, Path]]:
    """(image, label) pairs with the same stem; labels are ``STEM.png``. Images without a label are skipped."""
    wanted = set(stems) if stems is not None else None
    pairs = []
    for img in sorted(p for p in images_dir.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES):
        if wanted is not None and img.stem not in wanted:
            continue
        lab = labels_dir / f"{img.stem}.png"
        if lab.exists():
            pairs.append((img, lab))
    return pairs


def evaluate(pairs: list[tuple[Path, Path]], segmenter: Segmenter,
             on_progress: Callable[[int, int, str, str | None], None] | None = None) -> EvalState:
    """Accumulate the confusion matrix; a bad image or label is recorded in ``errors`` and skipped."""
    state = EvalState()
    for i, (img_path, lab_path) in enumerate(pairs, 1):
        error = None
        try:
            image = read_image(img_path)
            label = read_label(lab_path, image.shape[:2])
            t0 = time.perf_counter()
            seg = segmenter.predict(image)
            state.seconds += time.perf_counter() - t0
            state.confusion += confusion_matrix(label, seg.class_ids, NUM_CLASSES)
            state.images += 1
        except ImageError as exc:
            error = str(exc)
            state.errors.append(error)
        if on_progress:
            on_progress(i, len(pairs), img_path.name, error)
    return state


def report(state: EvalState, table: RiskTable, segmenter: Segmenter) -> dict:
    """The metrics JSON: ``classes``, ``risk`` (with ``confusion``), ``images``, ``images_per_s``, ..."""
    risk_cm = fold_confusion(state.confusion, table.levels, NUM_LEVELS)
    classes = summarize(state.confusion)
    risk = summarize(risk_cm)
    return {
        "classes": {**classes, "names": list(CLASS_NAMES), "confusion": state.confusion.tolist()},
        "risk": {**risk, "confusion": risk_cm.tolist()},
        "person_iou": classes["per_class_iou"][CLASS_NAMES.index("person")],
        "high_risk_called_safe": under_predicted_share(risk_cm, (4, 5), 1),
        "people_called_safe": under_predicted_share(risk_cm, (5,), 1),
        "images": state.images,
        "images_per_s": state.images / state.seconds if state.seconds else None,
        "errors": state.errors,
        "model": {"name": segmenter.card.name, "version": segmenter.card.version, "sha256": segmenter.card.sha256,
                  "size_policy": segmenter.policy},
        "risk_table": {"name": table.name, "version": table.version},
    }


def write_plots(result: dict, out_dir: Path) -> list[Path]:
    from app.risk.plots import plot_confusion, plot_iou_bars

    out_dir.mkdir(parents=True, exist_ok=True)
    level_names = [f"{lv.level} {lv.name}" for lv in LEVELS]
    return [
        plot_confusion(np.array(result["risk"]["confusion"]), level_names, out_dir / "risk_confusion.png",
                       "Risk levels (row-normalised)"),
        plot_confusion(np.array(result["classes"]["confusion"]), list(CLASS_NAMES), out_dir / "class_confusion.png",
                       "Classes (row-normalised)"),
        plot_iou_bars(result["classes"]["per_class_iou"], list(CLASS_NAMES), out_dir / "class_iou.png",
                      f"Per-class IoU (mIoU {result['classes']['miou']:.3f})", [c.color for c in CLASSES]),
        plot_iou_bars(result["risk"]["per_class_iou"], level_names, out_dir / "risk_iou.png",
                      f"Per-level IoU (mIoU {result['risk']['miou']:.3f})", [lv.color for lv in LEVELS]),
    ]


def format_summary(result: dict) -> str:
    c, r = result["classes"], result["risk"]

    def f(v: float | None) -> str:
        return "n/a" if v is None else f"{v:.4f}"

    lines = [
        f"images: {result['images']}  ({f(result['images_per_s'])} images/s)",
        f"{'':8s} {'acc':>8s} {'mIoU':>8s} {'F1':>8s} {'bal.acc':>8s}",
        f"{'classes':8s} {f(c['acc']):>8s} {f(c['miou']):>8s} {f(c['f1']):>8s} {f(c['bal_acc']):>8s}",
        f"{'risk':8s} {f(r['acc']):>8s} {f(r['miou']):>8s} {f(r['f1']):>8s} {f(r['bal_acc']):>8s}",
        f"person IoU: {f(result['person_iou'])}   true level 4/5 pixels predicted at level <= 1: "
        f"{f(result['high_risk_called_safe'])}",
    ]
    return "\n".join(lines)
