"""``groundrisk retrain``: fine-tune the active model on accepted labels (plus the base training set when
it is there), evaluate old and new on the same images, register the new model as a (not yet active) version.

The before/after comparison that matters is on **held-out corrections**: a share of the accepted labels
(``RetrainOptions.holdout``, a fifth by default, spread over the labels' order) is kept out of training, so
"after" there is measured on images the new model never trained on (the trained-on corrections are compared
too, but a fine-tune always looks better on its own training images: bench/corrections.py measured losses on
unseen images of the same flight where the trained-on ones gained). Held-out video frames next to a trained
frame show nearly the same ground, so their figure is optimistic too. Each comparison includes the safety
figure (true level-4/5 pixels predicted at level <= 1), and :func:`verdict` reads them for the UI.

Accepted labels are written as lossless PNG pairs under ``out_dir/corrections``; training starts from the
active model's ONNX weights (``TrainConfig.init_from``); the result is exported to ONNX with a card.

From the UI (POST /api/models/retrain) it is a Job of kind ``retrain`` (:func:`enqueue`, one queued or running at
a time) that a worker runs with :func:`run`: its options and actor are ``job.params``, its files go to
``<data dir>/models/retrain-<job id>``, its progress is the job's; a cancel stops the training at its next
iteration (nothing is registered), a worker's shutdown puts it back in the queue and the next run resumes from
the last checkpoint; ``job.result`` is the model version and a metrics summary.
"""

from __future__ import annotations

import json
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from sqlalchemy import select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from app import models
from app.config import Settings
from app.maps.images import media_rgb
from app.ml.model_card import ARCHITECTURES, load_card, write_card
from app.ml.segmenter import Segmenter
from app.risk.metrics import confusion_matrix, fold_confusion, summarize, under_predicted_share
from app.risk.tables import default_table
from app.risk.taxonomy import NUM_CLASSES, NUM_LEVELS
from app.services import audit, jobs, model_versions
from app.services import labels as label_service
from app.services.errors import Invalid
from app.storage import Storage
from app.vocabulary import ACTIVE, JobKind, JobStatus

KEEP_START = 0.5
"""Share of the start model's weights blended into the fine-tuned model (``blend_with_start``, WiSE-FT):
bench/corrections.py --blend, on 120 never-seen SDD images, measured the fine-tune's losses against its start
(risk mIoU, person IoU) shrinking to a few tenths of theirs at 0.5, its class-mIoU gain mostly kept
(docs/corrections.md, "Blended with the start")."""

BASE_PER_EPOCH = 16
"""Replay (``TrainConfig.base_per_epoch``): an epoch is the corrections plus this many base images' worth of crops,
drawn from the whole base set, so a retrain on N corrections lasts as long as one on N + 16 images however large
the base set, and the corrections keep their share of the batches: the recipe bench/corrections.py measures
(``--base 196 --base-per-epoch 16``; docs/corrections.md, "Replay")."""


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
    lr: float = 1.5e-4  # a fine-tune from a converged model: v3's own (bench/corrections.py lost IoU at 6e-4)
    freeze_bn: bool = True  # keep the model's BatchNorm statistics: re-estimating them from a few corrections in
    # batches of 4 cost 5 class-mIoU points on unseen images (bench/corrections.py --freeze-bn,
    # docs/bench/corrections.md)
    freeze_encoder: bool = False  # train the decode head only (TrainConfig.freeze_encoder)
    keep_start: float = KEEP_START
    base_per_epoch: int | None = BASE_PER_EPOCH  # None: every base image in every epoch
    limit_base: int | None = None  # only the first N base train/val images
    threads: int | None = None
    flight_id: int | None = None
    resume: bool = False  # go on from out_dir/run/last.pt (a job interrupted by a shutdown)
    holdout: float = 0.2  # share of the accepted labels kept out of training to compare before/after on


MIN_LABELS_TO_HOLD_OUT = 3
"""Below this many accepted labels all of them train (holding one out would take half of the training)."""


def held_out_indices(n: int, share: float) -> list[int]:
    """Which of ``n`` accepted labels (in their order) are kept out of training: ``round(n * share)`` of them,
    at least one, spread evenly; none when ``share`` is 0 or there are fewer than MIN_LABELS_TO_HOLD_OUT."""
    if share <= 0 or n < MIN_LABELS_TO_HOLD_OUT:
        return []
    k = min(n - 1, max(1, round(n * share)))
    return sorted({int((j + 0.5) * n / k) for j in range(k)})


COMPARISONS = {"held_out": "held-out corrections (not trained on)",
               "corrected": "trained-on corrections (optimistic)", "validation": "base validation set"}
"""The before/after comparisons a retrain records, in the order people should read them."""

Progress = Callable[[float, str], bool | None]
"""``progress(fraction_done, stage)`` of :func:`retrain`; a true answer stops it (``app.training.train.Stopped``)."""


def _metrics(seg: Segmenter, pairs: list[tuple[np.ndarray, np.ndarray]]) -> dict:
    cm = np.zeros((NUM_CLASSES, NUM_CLASSES), np.int64)
    for image, label in pairs:
        cm += confusion_matrix(label, seg.predict(image).class_ids, NUM_CLASSES)
    levels = fold_confusion(cm, default_table().levels, NUM_LEVELS)
    classes, risk = summarize(cm), summarize(levels)
    return {"class_miou": classes["miou"], "class_iou": classes["per_class_iou"], "risk_miou": risk["miou"],
            "level_iou": risk["per_class_iou"], "high_risk_called_safe": under_predicted_share(levels),
            "pixels": int(cm.sum())}


def _compare(old: Segmenter, new: Segmenter, pairs: list[tuple[np.ndarray, np.ndarray]]) -> dict | None:
    return {"before": _metrics(old, pairs), "after": _metrics(new, pairs), "images": len(pairs)} if pairs else None


def _label_ref(row: models.Label) -> dict:
    return {"label_id": row.id, "media_id": row.media_id, "version": row.version}


def verdict(metrics: dict) -> dict:
    """What a retrain's held-out comparison says: ``status`` ``better`` (class and risk mIoU up, safety figure
    not worse), ``worse`` (any of them worse) or ``unmeasured`` (no held-out corrections), and why."""
    held = metrics.get("held_out")
    if not held:
        return {"status": "unmeasured", "reason": f"no held-out corrections (fewer than {MIN_LABELS_TO_HOLD_OUT} "
                "accepted labels, holdout 0, or retrained before held-out comparisons existed): the new model is "
                "untested on unseen images"}
    b, a = held["before"], held["after"]
    worse = [f"{name} {_f(b[k])} -> {_f(a[k])}" for k, name in (("class_miou", "class mIoU"),
                                                                 ("risk_miou", "risk mIoU"))
             if b[k] is not None and a[k] is not None and a[k] < b[k]]
    hb, ha = b.get("high_risk_called_safe"), a.get("high_risk_called_safe")
    if hb is not None and ha is not None and ha > hb:
        worse.append(f"level 4/5 called safe {hb:.2%} -> {ha:.2%}")
    n = held["images"]
    if worse:
        return {"status": "worse", "reason": f"worse on {n} held-out correction(s): " + ", ".join(worse)}
    return {"status": "better", "reason": f"not worse on {n} held-out correction(s)"}


def _base_val(opts: RetrainOptions) -> list[tuple[np.ndarray, np.ndarray]]:
    from app.training.dataset import load_pairs, read_split

    root = Path(opts.data_root)
    if not (root / "val.txt").exists():
        return []
    images, labels = load_pairs(root, read_split(root, root / "val.txt")[: opts.limit_base])
    return list(zip(images, labels))


def retrain(session: Session, storage: Storage, opts: RetrainOptions, *, actor: str,
            progress: Progress | None = None) -> dict:
    """Run the whole retraining; returns {"model_version": id, "metrics": before/after, ...}. ``progress`` is
    told each stage (the training's at most every few seconds); when it answers true, ``Stopped`` is raised
    before anything is registered."""
    from app.training.export import build_card, export_onnx, load_checkpoint
    from app.training.train import Stopped, TrainConfig, blend_with_start, train

    def report(fraction: float, stage: str) -> None:
        if progress is not None and progress(fraction, stage):
            raise Stopped(f"stopped while {stage}")

    if not 0 <= opts.holdout < 1:
        raise Invalid(f"holdout must be a share in [0, 1), not {opts.holdout}")
    if not 0 <= opts.keep_start < 1:
        raise Invalid(f"keep_start must be a share in [0, 1), not {opts.keep_start}")
    if opts.base_per_epoch is not None and opts.base_per_epoch < 0:
        raise Invalid(f"base_per_epoch must be a count of base images (0 or more) or all, not {opts.base_per_epoch}")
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
    report(0.01, "writing corrections")
    out = Path(opts.out_dir)
    corr = out / "corrections"
    (corr / "images").mkdir(parents=True, exist_ok=True)
    (corr / "labels").mkdir(parents=True, exist_ok=True)
    held = set(held_out_indices(len(rows), opts.holdout))
    pairs, corrected, held_pairs = [], [], []
    for i, row in enumerate(rows):
        media = row.media
        rgb = media_rgb(storage, media)
        ids = label_service.read_mask(storage, row.mask_sha256)
        if i in held:
            held_pairs.append((rgb, ids))
            continue
        img_path, lab_path = corr / "images" / f"{media.id}.png", corr / "labels" / f"{media.id}.png"
        cv2.imwrite(str(img_path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        cv2.imwrite(str(lab_path), ids)
        pairs.append((str(img_path), str(lab_path)))
        corrected.append((rgb, ids))
    w, h = opts.input_w or card.input_width, opts.input_h or card.input_height
    cfg = TrainConfig(data_root=opts.data_root, out_dir=str(out / "run"), arch=card.architecture, pretrained=False,
                      input_w=w, input_h=h, crop=min(opts.crop, w, h), batch=opts.batch, lr=opts.lr, epochs=opts.epochs,
                      max_minutes=opts.max_minutes, threads=opts.threads, bf16=False, limit_train=opts.limit_base,
                      limit_val=opts.limit_base, extra_train=pairs, init_from=base.path, warmup_iters=5,
                      resume=opts.resume, freeze_bn=opts.freeze_bn, freeze_encoder=opts.freeze_encoder,
                      base_per_epoch=opts.base_per_epoch)
    t0 = time.monotonic()
    training_share = 0.9  # of the whole run: the rest is corrections, export and evaluation
    summary = train(cfg, None if progress is None else
                    lambda f, stage: progress(0.02 + (training_share - 0.02) * f, f"training: {stage}"))
    report(training_share, "exporting")
    model, _ = load_checkpoint(out / "run" / "best.pt")
    if opts.keep_start:
        blend_with_start(model, base.path, opts.keep_start)
    version = f"{card.version}+ft{len(model_versions.list_all(session))}"
    onnx_path = export_onnx(model, out / f"{card.name}-{version}.onnx", h, w)
    with_base = (Path(opts.data_root) / "train.txt").exists()
    training = {"data": "accepted labels" + (f" + base set {opts.data_root}" if with_base else ""),
                "labels": [_label_ref(r) for i, r in enumerate(rows) if i not in held],
                "held_out": [_label_ref(rows[i]) for i in sorted(held)],
                "parent_sha256": base.sha256, "epochs": summary["epochs"], "iterations": summary["iterations"],
                "train_images": summary["train_images"], "val_images": summary["val_images"],
                "class_weights": summary["class_weights"], "keep_start": opts.keep_start,
                "base_per_epoch": opts.base_per_epoch}
    new_card = build_card(onnx_path, card.architecture, card.name, version, w, h, training=training)
    write_card(new_card, onnx_path)
    report(training_share + 0.03, "evaluating before / after")
    old_seg = Segmenter.from_path(base.path, threads=opts.threads)
    new_seg = Segmenter.from_path(onnx_path, threads=opts.threads)
    val = _base_val(opts)
    metrics = {"held_out": _compare(old_seg, new_seg, held_pairs), "corrected": _compare(old_seg, new_seg, corrected),
               "validation": _compare(old_seg, new_seg, val), "training": training,
               "minutes": round((time.monotonic() - t0) / 60, 2)}
    metrics["verdict"] = verdict(metrics)
    report(0.99, "registering")
    row = model_versions.register(session, new_card, onnx_path, source="retrain", parent_id=base.id, metrics=metrics,
                                  actor=actor)
    (out / "retrain.json").write_text(json.dumps({"model_version": row.id, **metrics}, indent=1))
    return {"model_version": row.id, "onnx": str(onnx_path), "sha256": new_card.sha256, "metrics": metrics}


def active_job(session: Session) -> models.Job | None:
    """The retrain job queued, running or being cancelled, if any (there is at most one)."""
    return session.scalars(select(models.Job).where(models.Job.kind == JobKind.RETRAIN,
                                                    models.Job.status.in_(ACTIVE))
                           .order_by(models.Job.id.desc())).first()


def latest_job(session: Session) -> models.Job | None:
    """The newest retrain job, whatever its status."""
    return session.scalars(select(models.Job).where(models.Job.kind == JobKind.RETRAIN)
                           .order_by(models.Job.id.desc())).first()


def enqueue(session: Session, *, epochs: int, max_minutes: float, flight_id: int | None,
            actor: str) -> tuple[models.Job, bool]:
    """Queue a retrain job (audited); while one is queued or running, that one. Returns (job, whether it is new).
    The database's ix_job_one_active_retrain settles two requests at once: the second gets the first's job."""
    if (job := active_job(session)) is not None:
        return job, False
    try:
        job = jobs.enqueue(session, JobKind.RETRAIN, params={"epochs": epochs, "max_minutes": max_minutes,
                                                             "flight": flight_id, "actor": actor})
        audit.record(session, actor=actor, action="model.retrain", object_type="job", object_id=job.id,
                     after=JobStatus.QUEUED, detail={"epochs": epochs, "max_minutes": max_minutes, "flight": flight_id})
        session.commit()
    except IntegrityError:
        session.rollback()
        if (job := active_job(session)) is None:
            raise
        return job, False
    return job, True


def job_dir(settings: Settings, job: models.Job) -> Path:
    """Where a retrain job writes its corrections, checkpoints and model."""
    return settings.data_dir / "models" / f"retrain-{job.id}"


def run(session: Session, storage: Storage, settings: Settings, job: models.Job,
        stopping: Callable[[], bool] | None = None) -> None:
    """Do a claimed ``retrain`` job (its options in ``job.params``, the base set and threads from ``settings``);
    raise on failure (the worker records it). A cancel ends it 'cancelled' with nothing registered (its files are
    removed); ``stopping`` (the process shuts down) puts it back in the queue, to resume from its checkpoint."""
    from app.training.train import Stopped

    params = job.params or {}
    out = job_dir(settings, job)
    opts = RetrainOptions(out_dir=out, data_root=str(settings.training_data), epochs=params.get("epochs", 2),
                          max_minutes=params.get("max_minutes", 30.0), flight_id=params.get("flight"),
                          threads=settings.threads, resume=(out / "run" / "last.pt").exists())
    shutdown = {"asked": False, "at": 0.0}

    def report(fraction: float, stage: str) -> bool:
        jobs.progress(session, job, fraction, stage)
        shutdown["at"] = fraction
        if stopping is not None and stopping():
            shutdown["asked"] = True
            return True
        return jobs.cancelling(session, job)

    jobs.progress(session, job, job.progress, "resuming" if opts.resume else "starting")
    try:
        with jobs.keep_alive(session, job, every_s=min(60.0, settings.stale_s / 4)):
            result = retrain(session, storage, opts, actor=params.get("actor") or "system", progress=report)
    except Stopped:
        session.rollback()
        cancelled = not shutdown["asked"] or jobs.cancelling(session, job)
        if cancelled:  # its files go before it is shown cancelled
            shutil.rmtree(out, ignore_errors=True)
        jobs.stop(session, job, f"at {shutdown['at']:.0%}", shutdown=not cancelled)
        return
    jobs.finish(session, job, result={"model_version": result["model_version"], "sha256": result["sha256"],
                                      "metrics": metrics_summary(result["metrics"])})


def metrics_summary(metrics: dict) -> dict:
    """The headline of a retrain's metrics (the model version has them all): class and risk mIoU and the safety
    figure before and after on the held-out corrections, the trained-on ones (and the base validation set, if
    used), the verdict, training size and minutes."""
    keys = ("class_miou", "risk_miou", "high_risk_called_safe")
    out: dict = {name: {when: {k: m[when].get(k) for k in keys} for when in ("before", "after")}
                 for name in COMPARISONS if (m := metrics.get(name))}
    out["verdict"] = verdict(metrics)
    training = metrics.get("training", {})
    return out | {k: training.get(k) for k in ("epochs", "iterations", "train_images")} | \
        {"minutes": metrics.get("minutes")}


def format_comparison(metrics: dict) -> str:
    """Before/after per-level and per-class IoU as a text table."""
    from app.risk.taxonomy import CLASS_NAMES

    lines = [f"verdict: {verdict(metrics)['reason']}"]
    for name in COMPARISONS:
        m = metrics.get(name)
        if not m:
            continue
        b, a = m["before"], m["after"]
        hb, ha = b.get("high_risk_called_safe"), a.get("high_risk_called_safe")
        safe = "" if hb is None or ha is None else f", level 4/5 called safe {hb:.2%} -> {ha:.2%}"
        lines.append(f"{COMPARISONS[name]}: class mIoU {_f(b['class_miou'])} -> {_f(a['class_miou'])}, "
                     f"risk mIoU {_f(b['risk_miou'])} -> {_f(a['risk_miou'])}{safe}")
        lines += [f"  level {i}: {_f(x)} -> {_f(y)}" for i, (x, y) in enumerate(zip(b["level_iou"], a["level_iou"]))]
        lines += [f"  {CLASS_NAMES[i]:<14} {_f(x)} -> {_f(y)}" for i, (x, y) in
                  enumerate(zip(b["class_iou"], a["class_iou"])) if x is not None or y is not None]
    return "\n".join(lines)


def _f(x: float | None) -> str:
    return "  –  " if x is None else f"{x:.3f}"
